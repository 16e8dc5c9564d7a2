"""The repository's command-line tools, importable as a package (``from tools import
create_data``, ``from tools.analysis import tool_utils``) with the repository root on
``sys.path`` (pytest adds it: ``pythonpath = .`` in setup.cfg; README's test command also sets
``PYTHONPATH``).

Every script also runs as a file from any working directory (``python tools/train.py``,
``python /abs/path/tools/analysis/k_sweep.py``). Python then puts the script's own folder on
``sys.path``, not the repository root, so each entry point starts with the same guard::

    if not __package__:  # run as a file: import projects/ops/tools from this checkout
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # [2] in a subfolder

It does nothing when the module is imported as ``tools.<name>`` (or run with ``python -m``).
The editable install (``pip install -e .``) does not replace it: it installs ``projects`` and
``gaussianlss_ops`` only, and they point at the checkout that was installed, which need not be
the one a script runs from (a second clone or ``git worktree``). With the root on ``sys.path``,
the root's ``gaussianlss_ops.py`` loads this checkout's ``ops/`` folder under that name.
"""
