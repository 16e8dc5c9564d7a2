"""tools/ as mmdet3d lays it out, and how the tools find their code: no tool edits ``sys.path``
or imports ``tools``, and the tools run as files from an install (the packages setup.py
installs on the import path, not the checkout's root)."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TOOLS = REPO / 'tools'
#: the entry points at the top: mmdet3d's train/test and launchers, the README's two commands,
#: the quickstarts they run, the environment set-up both start with, and the one script a GPU
#: machine runs
TOP_LEVEL = {'__init__.py', 'bootstrap.sh', 'cuda_check.sh', 'train.py', 'test.py',
             'dist_train.sh', 'dist_test.sh', 'slurm_train.sh', 'slurm_test.sh',
             'torchrun_common.sh', 'quickstart.sh', 'quickstart.py', 'detection_quickstart.py',
             'run_tests.sh'}
FOLDERS = ('analysis_tools', 'dataset_converters', 'deployment', 'misc', 'model_converters')
SYS_PATH_EDIT = re.compile(r'sys\.path\s*(\.\s*(insert|append|extend)\b|\[[^\]]*\]\s*=|\+?=)')
IMPORTS_TOOLS = re.compile(r'^\s*(from\s+tools[\s.]|import\s+tools\b)')


def _scripts():
    return sorted(p for p in TOOLS.rglob('*.py') if '__pycache__' not in p.parts)


def test_the_top_level_holds_the_entry_points_and_the_rest_is_in_mmdet3d_folders():
    assert {p.name for p in TOOLS.iterdir() if p.is_file()} == TOP_LEVEL
    for folder in FOLDERS:
        assert list((TOOLS / folder).glob('*.py')), folder


def test_no_tool_edits_sys_path_or_imports_the_tools_package():
    found = [f'{p.relative_to(REPO)}:{n}: {line.strip()}' for p in _scripts()
             for n, line in enumerate(p.read_text().splitlines(), 1)
             if SYS_PATH_EDIT.search(line) or IMPORTS_TOOLS.match(line)]
    assert not found, '\n'.join(found)


@pytest.fixture(scope='module')
def install(tmp_path_factory) -> Path:
    """What an install puts on the import path: setup.py's packages (build_py), the op's
    compiled extension beside them."""
    site = tmp_path_factory.mktemp('site')
    proc = subprocess.run([sys.executable, 'setup.py', '-q', 'build_py', '--build-lib',
                           str(site)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for so in (REPO / 'ops').glob('_C*.so'):
        shutil.copy2(so, site / 'gaussianlss_ops' / so.name)
    assert (site / 'projects' / 'GaussianLSS' / 'gaussianlss_tools' / 'tool_utils.py').is_file()
    return site


@pytest.mark.parametrize('tool', [
    'train.py', 'detection_quickstart.py', 'analysis_tools/k_sweep.py',
    'analysis_tools/benchmark_onnx.py', 'dataset_converters/create_synthetic_nuscenes.py',
    'misc/visualize.py'])
def test_a_tool_runs_as_a_file_from_an_install(tool, install, tmp_path):
    """Run elsewhere, with the install and not the checkout's root on the import path (a tool
    that loads another, detection_quickstart.py and k_sweep.py, included)."""
    env = dict(os.environ, PYTHONPATH=str(install), OMP_NUM_THREADS='1')
    proc = subprocess.run([sys.executable, str(TOOLS / tool), '--help'], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith('usage: '), proc.stdout[:500]
