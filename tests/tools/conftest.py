"""Fixtures of the tool tests: the tiny synthetic nuScenes (once per session) and tiny
configs over it (quickstart model, 1-sample splits, no worker processes, short schedules).

The dataset lines repeat tests/models/test_train_and_test_tool.py's ``tiny_root`` (session
scope here: every tool test file shares one dataset).
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / 'configs' / 'quickstart'

TINY_CFG = '''_base_ = {base!r}
data_root = {root!r}
_loader = dict(batch_size=1, num_workers=0, persistent_workers=False)
train_dataloader = dict(**_loader, dataset=dict(data_root=data_root, indices={train}))
val_dataloader = dict(**_loader, dataset=dict(data_root=data_root, indices={val}))
test_dataloader = val_dataloader
train_cfg = dict(max_epochs={epochs}, val_interval={epochs})
param_scheduler = [
    dict(type='LinearLR', start_factor=0.5, by_epoch=False, begin=0, end=1),
    dict(type='CosineAnnealingLR', T_max={epochs}, by_epoch=True, begin=0, end={epochs},
         convert_to_iter_based=True)]
default_hooks = dict(logger=dict(interval=1), checkpoint=dict(interval={epochs}))
custom_hooks = [dict(type='GaussianLSSRetainedGaussiansHook')]
log_processor = dict(window_size=1)
env_cfg = dict(dist_cfg=dict(backend='gloo'))
'''


@pytest.fixture(scope='session', autouse=True)
def _register_plugin():
    import projects.GaussianLSS.gaussianlss  # noqa: F401
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


@pytest.fixture(scope='session')
def tiny_root(tmp_path_factory) -> Path:
    from projects.GaussianLSS.gaussianlss.datasets.synthetic import generate_synthetic_nuscenes

    root = Path(generate_synthetic_nuscenes(tmp_path_factory.mktemp('syn') / 'nus',
                                            preset='tiny', seed=0))
    sys.path.insert(0, str(REPO / 'tools'))
    try:
        import create_data
    finally:
        sys.path.pop(0)
    create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                      '--max-sweeps', '0'])
    return root


def write_tiny_config(path: Path, root: Path, base: str = 'gaussianlss_quickstart_cpu.py',
                      epochs: int = 2, train: int = 1, val: int = 1) -> Path:
    """A config over the tiny set: ``train``/``val`` first samples, ``epochs`` epochs."""
    path.write_text(TINY_CFG.format(base=str(QUICKSTART / base), root=str(root) + '/',
                                    epochs=epochs, train=train, val=val))
    return path


@pytest.fixture(scope='session')
def tiny_cfg(tiny_root, tmp_path_factory) -> Path:
    """GaussianLSS quickstart model on the tiny set: 2 epochs of 1 sample, val on 1."""
    return write_tiny_config(tmp_path_factory.mktemp('cfg') / 'glss_tiny.py', tiny_root)


@pytest.fixture(scope='session')
def tiny_lss_cfg(tiny_root, tmp_path_factory) -> Path:
    """The LSS baseline at the same size."""
    return write_tiny_config(tmp_path_factory.mktemp('cfg') / 'lss_tiny.py', tiny_root,
                             base='lss_quickstart_cpu.py')


@pytest.fixture(scope='session')
def random_checkpoint(tiny_cfg, tmp_path_factory) -> Path:
    """A checkpoint of the randomly initialised tiny GaussianLSS model."""
    import torch

    sys.path.insert(0, str(REPO / 'tools' / 'analysis'))
    try:
        import tool_utils
    finally:
        sys.path.remove(str(REPO / 'tools' / 'analysis'))
    torch.manual_seed(0)
    model = tool_utils.build_model(tool_utils.load_config(tiny_cfg))
    path = tmp_path_factory.mktemp('ckpt') / 'random.pth'
    torch.save(dict(state_dict=model.state_dict(), meta=dict()), path)
    return path
