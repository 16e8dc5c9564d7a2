"""Helpers of the tool tests: tiny configs over the tiny synthetic nuScenes (quickstart
model, first-N-sample splits, no worker processes, short schedules, the retained-Gaussians
hook)."""
from __future__ import annotations

from pathlib import Path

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


def write_tiny_config(path: Path, root: Path, base: str = 'gaussianlss_quickstart_cpu.py',
                      epochs: int = 2, train: int = 1, val: int = 1) -> Path:
    """A config over the tiny set: ``train``/``val`` first samples, ``epochs`` epochs."""
    path.write_text(TINY_CFG.format(base=str(QUICKSTART / base), root=str(root) + '/',
                                    epochs=epochs, train=train, val=val))
    return path
