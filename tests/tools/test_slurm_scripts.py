"""tools/slurm_train.sh and tools/slurm_test.sh: the srun command they build (a stand-in
``srun`` on PATH records it), with the repository's .venv python when there is one."""
from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = ('slurm_train.sh', 'slurm_test.sh', 'torchrun_common.sh')


def _executable(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return path


@pytest.fixture
def checkout(tmp_path):
    """A copy of the launchers in a bare checkout layout, and a recording srun on PATH."""
    (tmp_path / 'repo' / 'tools').mkdir(parents=True)
    for name in SCRIPTS:
        shutil.copy(REPO / 'tools' / name, tmp_path / 'repo' / 'tools' / name)
    log = tmp_path / 'srun.log'
    _executable(tmp_path / 'bin' / 'srun',
                f'#!/usr/bin/env bash\necho "PYTHONPATH=$PYTHONPATH" > {log}\n'
                f'for a in "$@"; do echo "$a" >> {log}; done\n')
    env = dict(os.environ, PATH=f'{tmp_path / "bin"}:{os.environ["PATH"]}')
    env.pop('PYTHON', None)
    for k in ('GPUS', 'GPUS_PER_NODE', 'CPUS_PER_TASK', 'SRUN_ARGS'):
        env.pop(k, None)
    return tmp_path / 'repo', log, env


def _run(repo: Path, script: str, args: list[str], env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', str(repo / 'tools' / script), *args], env=env,
                          capture_output=True, text=True)


def test_slurm_train_uses_the_venv_python(checkout):
    repo, log, env = checkout
    venv_python = _executable(repo / '.venv' / 'bin' / 'python', '#!/bin/sh\n')
    env['GPUS'], env['SRUN_ARGS'] = '4', '--quotatype=auto --exclusive'
    proc = _run(repo, 'slurm_train.sh', ['gpu', 'glss', 'cfg.py', 'wd', '--amp'], env)
    assert proc.returncode == 0, proc.stderr
    lines = log.read_text().splitlines()
    assert lines[0] == f'PYTHONPATH={repo}:' + os.environ.get('PYTHONPATH', '')
    assert lines[1:] == [
        '-p', 'gpu', '--job-name=glss', '--gres=gpu:4', '--ntasks=4', '--ntasks-per-node=4',
        '--cpus-per-task=5', '--kill-on-bad-exit=1', '--quotatype=auto', '--exclusive',
        str(venv_python), '-u', str(repo / 'tools' / 'train.py'), 'cfg.py', '--work-dir', 'wd',
        '--amp', '--launcher', 'slurm']


def test_slurm_test_without_venv_uses_python_from_path(checkout):
    repo, log, env = checkout
    env['GPUS'], env['GPUS_PER_NODE'] = '16', '8'
    proc = _run(repo, 'slurm_test.sh', ['gpu', 'ev', 'cfg.py', 'ck.pth', '--show-dir', 's'],
                env)
    assert proc.returncode == 0, proc.stderr
    lines = log.read_text().splitlines()[1:]
    assert lines[:7] == ['-p', 'gpu', '--job-name=ev', '--gres=gpu:8', '--ntasks=16',
                         '--ntasks-per-node=8', '--cpus-per-task=5']
    assert lines[8:] == ['python', '-u', str(repo / 'tools' / 'test.py'), 'cfg.py', 'ck.pth',
                         '--show-dir', 's', '--launcher', 'slurm']


def test_slurm_scripts_reject_bad_input(checkout):
    repo, log, env = checkout
    proc = _run(repo, 'slurm_train.sh', ['gpu', 'job', 'cfg.py'], env)
    assert proc.returncode == 2 and 'usage: bash tools/slurm_train.sh' in proc.stderr
    env['GPUS'] = 'eight'
    proc = _run(repo, 'slurm_test.sh', ['gpu', 'job', 'cfg.py', 'ck.pth'], env)
    assert proc.returncode == 2 and "GPUS must be a positive integer, got 'eight'" in proc.stderr
    assert not log.exists()  # srun never ran
