"""Fixtures of the tool tests: the tiny synthetic nuScenes (once per session) and tiny
configs over it (quickstart model, 1-sample splits, no worker processes, short schedules).

The dataset is the suite-wide ``tiny_nuscenes_root`` (tests/conftest.py), shared by every
test file.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from tool_test_helpers import write_tiny_config


@pytest.fixture(scope='session')
def tiny_cfg(tiny_nuscenes_root, tmp_path_factory) -> Path:
    """GaussianLSS quickstart model on the tiny set: 2 epochs of 1 sample, val on 1."""
    return write_tiny_config(tmp_path_factory.mktemp('cfg') / 'glss_tiny.py', tiny_nuscenes_root)


@pytest.fixture(scope='session')
def tiny_lss_cfg(tiny_nuscenes_root, tmp_path_factory) -> Path:
    """The LSS baseline at the same size."""
    return write_tiny_config(tmp_path_factory.mktemp('cfg') / 'lss_tiny.py', tiny_nuscenes_root,
                             base='lss_quickstart_cpu.py')


@pytest.fixture(scope='session')
def random_checkpoint(tiny_cfg, tmp_path_factory) -> Path:
    """A checkpoint of the randomly initialised tiny GaussianLSS model."""
    import torch

    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    torch.manual_seed(0)
    model = tool_utils.build_model(tool_utils.load_config(tiny_cfg))
    path = tmp_path_factory.mktemp('ckpt') / 'random.pth'
    torch.save(dict(state_dict=model.state_dict(), meta=dict()), path)
    return path
