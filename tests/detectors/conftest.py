"""Fixtures of the detector tests: the registries, the mmdet3d scope and the tiny synthetic
nuScenes set (v1.0-mini format: 3 mini_train + 3 mini_val keyframes, 400x225 images) with its
info files, generated once per session as tests/models does."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='session', autouse=True)
def _register_plugin():
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers every subpackage)
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def tiny_det_root(tiny_nuscenes_root) -> Path:
    """The suite's tiny synthetic set (tests/conftest.py)."""
    return tiny_nuscenes_root
