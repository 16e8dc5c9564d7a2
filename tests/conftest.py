"""Suite-wide fixtures and markers.

- Every test runs with the plugin imported (all its modules registered in mmdet3d's
  registries) and mmdet3d as the default scope, once per session; on a machine with torch
  alone (no mmdet3d: the GPU check runs ``tests/ops`` there) this does nothing.
- Tests marked ``cuda`` (or parametrised with a CUDA device) skip when no GPU is present, so
  the same files run in CPU-only CI and on a GPU machine.
- ``nuscenes_sample_dir`` is the real nuScenes keyframe shipped beside the repository in
  ``../shared/data/nuscenes_sample``; tests using it skip cleanly in a user's clone without it.
- ``tiny_nuscenes_root`` is the tiny synthetic nuScenes set (v1.0-mini format, 3 mini_train +
  3 mini_val keyframes, 400x225 images) with its mmdet3d info files, made once per session.
  Tests read it and write elsewhere (``tmp_path``).
- ``real_sample`` / ``real_info``: that keyframe's mmdet3d v2 info file (folder and content /
  its one ``data_list`` entry).

- The processes the tests start (the tools run as files, torchrun's ranks, the documented
  commands) import this checkout: pytest puts its root on ``sys.path`` (``pythonpath = .``)
  and it is exported on ``PYTHONPATH`` for them (as ``tools/run_tests.sh`` does), in place of
  whatever checkout an editable install points at.

Fixtures that belong to one folder stay in its conftest: ``tests/tools/conftest.py`` (tiny
configs and a random checkpoint for the tools), ``tests/view_transforms/conftest.py`` (a
fixed seed per test).
"""
import importlib.util
import os
import pickle
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
NUSCENES_SAMPLE_DIR = REPO_ROOT.parent / 'shared' / 'data' / 'nuscenes_sample'
SAMPLE_PKL = 'n015-2018-07-24-11-22-45+0800.pkl'


def pytest_configure(config):
    paths = [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]
    if not paths or Path(paths[0]).resolve() != REPO_ROOT:
        os.environ['PYTHONPATH'] = os.pathsep.join([str(REPO_ROOT), *paths])


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason='needs a CUDA device (torch.cuda.is_available() is False)')
    for item in items:
        if 'cuda' in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope='session', autouse=True)
def _register_plugin():
    if importlib.util.find_spec('mmdet3d') is None:
        return  # torch-only machine: only the op tests can run
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers every subpackage)
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope='session')
def nuscenes_sample_dir() -> Path:
    if not (NUSCENES_SAMPLE_DIR / 'README.md').is_file():
        pytest.skip(f'the real nuScenes keyframe is not at {NUSCENES_SAMPLE_DIR} '
                    '(only the project workspace has ../shared)')
    return NUSCENES_SAMPLE_DIR


@pytest.fixture(scope='session')
def real_sample(nuscenes_sample_dir) -> tuple[Path, dict]:
    """The real keyframe's folder and its v2 info file's content."""
    path = nuscenes_sample_dir / SAMPLE_PKL
    if not path.is_file():
        pytest.skip(f'{path} is missing')
    with open(path, 'rb') as f:
        return nuscenes_sample_dir, pickle.load(f)


@pytest.fixture(scope='session')
def real_info(real_sample) -> dict:
    """The real keyframe's mmdet3d v2 info (its one ``data_list`` entry)."""
    return real_sample[1]['data_list'][0]


@pytest.fixture(scope='session')
def tiny_nuscenes_root(tmp_path_factory) -> Path:
    """Root of the tiny synthetic set with ``nuscenes_infos_{train,val}.pkl``."""
    from projects.GaussianLSS.nuscenes_synthetic import generate_synthetic_nuscenes

    root = Path(generate_synthetic_nuscenes(tmp_path_factory.mktemp('syn') / 'nus',
                                            preset='tiny', seed=0))
    from tools.dataset_converters import create_data
    create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                      '--max-sweeps', '0'])
    return root
