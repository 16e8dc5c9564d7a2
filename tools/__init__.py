"""The repository's command-line tools: scripts, laid out as mmdet3d's ``tools/``.

Every tool runs as a file from any working directory (``python tools/train.py``,
``python /abs/path/tools/analysis_tools/k_sweep.py``) and changes nothing on ``sys.path``.
It imports installed packages only: the plugin (``projects.GaussianLSS.gaussianlss``), the
code the tools share (``projects.GaussianLSS.gaussianlss_tools``: ``tool_utils``, the
depth-uncertainty analysis, the pictures and plots), the synthetic-data generator
(``projects.GaussianLSS.nuscenes_synthetic``) and the op (``gaussianlss_ops``), which
``pip install -e .`` installs (the bootstrap does it; ``pip install .`` installs the same
packages). A tool that runs another one (``k_sweep.py`` trains with ``train.py``) loads it
from its file with ``tool_utils.load_tool``; no tool imports ``tools``.

Which checkout's code runs: the installed one. An editable install points at the checkout it
was made from; to run another checkout (a second clone, a ``git worktree``), put its root
first on the import path, ``PYTHONPATH=$PWD``. The shell entry points do that for their own
checkout (``quickstart.sh``, ``run_tests.sh``, ``dist_*.sh``, ``slurm_*.sh``), as does pytest
(``pythonpath = .`` in setup.cfg); the root's ``gaussianlss_ops.py`` then loads that
checkout's ``ops/`` under the op's name.

This file makes ``tools`` a package for the tests (``from tools import train``, with the root
on ``sys.path``).
"""
