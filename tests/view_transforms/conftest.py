"""Fixtures of the view-transformer tests: registries, the real keyframe's info."""
from __future__ import annotations

import pickle

import pytest
import torch

SAMPLE_PKL = 'n015-2018-07-24-11-22-45+0800.pkl'


@pytest.fixture(scope='session', autouse=True)
def _registered():
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers the plugin)
    import projects.GaussianLSS.gaussianlss.view_transforms  # noqa: F401
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(autouse=True)
def _seeded():
    torch.manual_seed(0)


@pytest.fixture(scope='session')
def real_info(nuscenes_sample_dir) -> dict:
    """The real keyframe's mmdet3d v2 info (skips without ../shared)."""
    path = nuscenes_sample_dir / SAMPLE_PKL
    if not path.is_file():
        pytest.skip(f'{path} is missing')
    with open(path, 'rb') as f:
        return pickle.load(f)['data_list'][0]
