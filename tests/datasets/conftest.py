"""Fixtures of the data-layer tests: the registries and the real keyframe."""
from __future__ import annotations

from pathlib import Path

import pytest

SHARED_SAMPLE = Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'nuscenes_sample'
SAMPLE_PKL = 'n015-2018-07-24-11-22-45+0800.pkl'


@pytest.fixture(scope='session', autouse=True)
def _mmdet3d_scope():
    import projects.GaussianLSS.gaussianlss.datasets  # noqa: F401  (registers our modules)
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def real_sample() -> tuple[Path, dict]:
    """The real keyframe's folder and its v2 info; skips without ../shared."""
    if not (SHARED_SAMPLE / SAMPLE_PKL).is_file():
        pytest.skip(f'the real nuScenes keyframe is not at {SHARED_SAMPLE}')
    import pickle

    with open(SHARED_SAMPLE / SAMPLE_PKL, 'rb') as f:
        data = pickle.load(f)
    return SHARED_SAMPLE, data
