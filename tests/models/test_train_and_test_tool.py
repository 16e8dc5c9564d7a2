"""A few training iterations on the tiny synthetic set lower the loss, and tools/test.py on
the saved checkpoint reproduces the metric of the run."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'configs' / 'quickstart' / 'gaussianlss_quickstart_cpu.py'


@pytest.fixture(scope='module')
def tiny_root(tiny_nuscenes_root) -> Path:
    """The suite's tiny synthetic set (tests/conftest.py)."""
    return tiny_nuscenes_root


def _options(root: Path, work_dir: Path) -> list[str]:
    r = str(root) + '/'
    opts = [f'train_dataloader.dataset.data_root={r}', f'val_dataloader.dataset.data_root={r}',
            f'test_dataloader.dataset.data_root={r}']
    for split in ('train', 'val', 'test'):
        opts += [f'{split}_dataloader.num_workers=0', f'{split}_dataloader.persistent_workers=False',
                 f'{split}_dataloader.batch_size=1']
    # one train sample, seen repeatedly: the loss must go down
    opts += ['train_dataloader.dataset.indices=1', 'val_dataloader.dataset.indices=2',
             'test_dataloader.dataset.indices=2', 'train_cfg.max_epochs=12',
             'train_cfg.val_interval=12', 'default_hooks.checkpoint.interval=12',
             'default_hooks.logger.interval=1', 'param_scheduler.0.end=2',
             'param_scheduler.1.T_max=12', 'param_scheduler.1.end=12',
             'optim_wrapper.optimizer.lr=0.005',
             # no augmentation: the same sample every iteration
             'train_dataloader.dataset.pipeline.2.rot_lim=(0.0,0.0)',
             'train_dataloader.dataset.pipeline.2.bot_pct_lim=(0.0,0.0)',
             'train_dataloader.dataset.pipeline.3.rot_range=(0.0,0.0)',
             'train_dataloader.dataset.pipeline.3.flip_x_prob=0.0',
             'train_dataloader.dataset.pipeline.3.flip_y_prob=0.0']
    return opts


def test_training_lowers_loss_and_test_tool_reproduces_metric(tiny_root, tmp_path):
    sys.path.insert(0, str(REPO / 'tools'))
    try:
        import test as test_tool
        import train as train_tool
    finally:
        sys.path.pop(0)
    work = tmp_path / 'work'
    runner = train_tool.main([str(CONFIG), '--work-dir', str(work), '--cfg-options',
                              *_options(tiny_root, work)])
    losses = runner.message_hub.get_scalar('train/loss').data[0]
    seg = runner.message_hub.get_scalar('train/loss_vehicle_seg').data[0]
    assert len(losses) >= 10
    assert sum(losses[-3:]) < sum(losses[:3]), f'loss did not go down: {losses}'
    assert sum(seg[-3:]) < 0.8 * sum(seg[:3]), f'segmentation loss did not go down: {seg}'
    val = {k: v for k, v in runner.message_hub.log_scalars.items()
           if k.startswith('val/vehicle/')}
    assert val, 'the run was not evaluated'
    ckpt = work / 'epoch_12.pth'
    assert ckpt.is_file()
    metrics = test_tool.main([str(CONFIG), str(ckpt), '--work-dir', str(tmp_path / 'test'),
                              '--out-json', str(tmp_path / 'm.json'), '--cfg-options',
                              *_options(tiny_root, work)])
    for key in ('vehicle/iou@0.50', 'vehicle/iou_max'):
        assert metrics[key] == pytest.approx(val[f'val/{key}'].current(), abs=1e-6)
    assert (tmp_path / 'm.json').is_file()
