"""Suite-wide fixtures and markers.

- Tests marked ``cuda`` (or parametrised with a CUDA device) skip when no GPU is present, so
  the same files run in CPU-only CI and on a GPU machine.
- ``nuscenes_sample_dir`` is the real nuScenes keyframe shipped beside the repository in
  ``../shared/data/nuscenes_sample``; tests using it skip cleanly in a user's clone without it.
"""
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
NUSCENES_SAMPLE_DIR = REPO_ROOT.parent / 'shared' / 'data' / 'nuscenes_sample'


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason='needs a CUDA device (torch.cuda.is_available() is False)')
    for item in items:
        if 'cuda' in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope='session')
def nuscenes_sample_dir() -> Path:
    if not (NUSCENES_SAMPLE_DIR / 'README.md').is_file():
        pytest.skip(f'the real nuScenes keyframe is not at {NUSCENES_SAMPLE_DIR} '
                    '(only the project workspace has ../shared)')
    return NUSCENES_SAMPLE_DIR
