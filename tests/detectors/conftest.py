"""Fixtures of the detector tests: the registries, the mmdet3d scope and the tiny synthetic
nuScenes set (v1.0-mini format: 3 mini_train + 3 mini_val keyframes, 400x225 images) with its
info files, generated once per session as tests/models does."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='session', autouse=True)
def _register_plugin():
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers every subpackage)
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def tiny_det_root(tmp_path_factory) -> Path:
    """Root of the tiny synthetic dataset with ``nuscenes_infos_{train,val}.pkl``."""
    from projects.GaussianLSS.gaussianlss.datasets.synthetic import generate_synthetic_nuscenes

    root = Path(generate_synthetic_nuscenes(tmp_path_factory.mktemp('syn_det') / 'nus',
                                            preset='tiny', seed=0))
    sys.path.insert(0, str(REPO / 'tools'))
    try:
        import create_data
    finally:
        sys.path.pop(0)
    create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                      '--max-sweeps', '0'])
    return root
