"""Source-checkout entry of the op package: ``import gaussianlss_ops`` loads this checkout's
``ops/`` folder under that name. Not installed.

The op's sources live in ``ops/``; an install maps them onto the top-level package
``gaussianlss_ops`` (``package_dir`` in setup.py), so the distribution claims no generic name
such as ``ops``. A process that runs from a checkout (pytest's ``pythonpath = .``,
``PYTHONPATH=.`` as the tools' shell entry points set it) has the checkout's root first on
``sys.path`` and gets this module instead of whatever is installed, which may point at
another checkout (a second clone or ``git worktree``): exactly as when the folder itself was
the import name. The module replaces itself with the real package (``__path__`` = ``ops/``),
so ``gaussianlss_ops`` and its submodules are the same objects as in an install.
"""
import importlib.util
import os.path as osp
import sys

# abspath, not realpath: a symlink to this file in another root (the documented-commands test
# links the checkout's entries into a workspace) must load that root's ops/.
_DIR = osp.join(osp.dirname(osp.abspath(__file__)), 'ops')
_spec = importlib.util.spec_from_file_location(
    __name__, osp.join(_DIR, '__init__.py'), submodule_search_locations=[_DIR])
_package = importlib.util.module_from_spec(_spec)
sys.modules[__name__] = _package
_spec.loader.exec_module(_package)
