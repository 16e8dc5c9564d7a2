"""GaussianLSSTotalBatchHook: a loud warning at start-up when GPUs x batch per GPU is not the
recipe's total batch (auto_scale_lr.base_batch_size), tested with a fake runner."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
OFFICIAL = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_vehicle_official.py'
NUSC_TRAIN = 28130  # nuScenes v1.0-trainval training samples


class _Log:
    def __init__(self):
        self.records = []

    def info(self, msg):
        self.records.append(('info', msg))

    def warning(self, msg):
        self.records.append(('warning', msg))


def _runner(world_size, batch_size, base=8, enable=False, loop='IterBasedTrainLoop',
            max_iters=360000, dataset_len=NUSC_TRAIN):
    cfg = Config(dict(train_dataloader=dict(batch_size=batch_size),
                      train_cfg=dict(type=loop, max_iters=max_iters),
                      **({} if base is None else dict(
                          auto_scale_lr=dict(enable=enable, base_batch_size=base)))))
    return SimpleNamespace(cfg=cfg, world_size=world_size, logger=_Log(),
                           train_loop=SimpleNamespace(max_iters=max_iters),
                           train_dataloader=SimpleNamespace(dataset=range(dataset_len),
                                                            batch_size=batch_size))


def _hook():
    from mmdet3d.registry import HOOKS

    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers the hook)
    return HOOKS.build(dict(type='GaussianLSSTotalBatchHook'))


def test_the_recipes_total_is_one_info_line():
    runner = _runner(2, 4)
    _hook().before_train(runner)
    assert runner.logger.records == [('info', runner.logger.records[0][1])]
    assert 'total batch 8 = 2 GPU(s) x 4' in runner.logger.records[0][1]


@pytest.mark.parametrize('world, batch, gpus_fix, batch_fix, epochs', [
    (1, 4, 'train on 2 GPU(s)', 'train_dataloader.batch_size=8', '51.2'),
    (4, 4, 'train on 2 GPU(s)', 'train_dataloader.batch_size=2', '204.8'),
    (8, 4, 'train on 2 GPU(s)', 'train_dataloader.batch_size=1', '409.5'),
    (3, 4, 'train on 2 GPU(s)', None, '153.6'),
])
def test_another_total_warns_loudly_with_the_epochs_and_the_fixes(world, batch, gpus_fix,
                                                                  batch_fix, epochs):
    runner = _runner(world, batch)
    _hook().before_train(runner)
    [(level, msg)] = runner.logger.records
    assert level == 'warning'
    assert '!' * 40 in msg  # loud
    assert f'TOTAL BATCH {world * batch} = {world} GPU(s) x {batch}' in msg
    assert "recipe's 8" in msg and 'NOT scaled' in msg
    assert f'360,000 iterations are {epochs} epochs' in msg
    assert '102.4 at the recipe\'s 8' in msg  # 360,000 x 8 / 28,130
    assert gpus_fix in msg and '--auto-scale-lr' in msg
    assert (batch_fix in msg) if batch_fix else 'train_dataloader.batch_size=' not in msg


def test_with_auto_scale_lr_it_says_the_lr_was_scaled():
    runner = _runner(4, 4, enable=True, loop='EpochBasedTrainLoop')
    _hook().before_train(runner)
    [(level, msg)] = runner.logger.records
    assert level == 'warning'
    assert 'scaled the learning rate by 16/8 = 2' in msg
    assert 'iterations are' not in msg  # an epoch-based schedule keeps its epochs


def test_without_a_recipe_it_says_nothing():
    runner = _runner(1, 2, base=None)
    _hook().before_train(runner)
    assert runner.logger.records == []


def test_the_nuscenes_configs_have_the_hook_and_the_recipes_total():
    """Every nuScenes config (default_runtime.py) runs the hook and states its recipe's
    total batch, 8 = 4 per GPU x 2; the CPU quickstarts (cpu_runtime.py) do not warn."""
    configs = sorted(p for p in (REPO / 'configs').rglob('*.py')
                     if '_base_' not in p.parts and 'bevfusion' not in p.parts)
    nuscenes = [p for p in configs if 'quickstart' not in p.parts and 'cpu' not in p.stem]
    assert OFFICIAL in nuscenes
    for path in nuscenes:
        cfg = Config.fromfile(str(path))
        assert cfg.default_hooks.total_batch.type == 'GaussianLSSTotalBatchHook', path.name
        assert cfg.auto_scale_lr == dict(enable=False, base_batch_size=8), path.name
        assert cfg.train_dataloader.batch_size == 4, path.name
    for path in configs:
        if 'quickstart' in path.parts:
            assert Config.fromfile(str(path)).default_hooks.total_batch.enabled is False, \
                path.name


def test_switched_off_it_says_nothing():
    from mmdet3d.registry import HOOKS

    runner = _runner(1, 2)
    HOOKS.build(dict(type='GaussianLSSTotalBatchHook', enabled=False)).before_train(runner)
    assert runner.logger.records == []


def test_a_real_runner_logs_it_when_training_starts(tmp_path):
    """mmengine's Runner with the hook as a default hook (as default_runtime.py registers it):
    the warning reaches the run's log with the runner's real world size and batch."""
    import torch
    from mmengine.logging import MMLogger
    from mmengine.model import BaseModel
    from mmengine.runner import Runner

    import projects.GaussianLSS.gaussianlss  # noqa: F401

    class Toy(BaseModel):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Linear(1, 1)

        def forward(self, inputs, data_samples=None, mode='loss'):
            return dict(loss=self.w(torch.stack(inputs)).square().mean())

    runner = Runner(
        model=Toy(), work_dir=str(tmp_path),
        train_dataloader=dict(batch_size=2, dataset=[dict(inputs=torch.ones(1))] * 4,
                              sampler=dict(type='DefaultSampler', shuffle=False),
                              collate_fn=dict(type='pseudo_collate')),
        train_cfg=dict(by_epoch=False, max_iters=1),
        optim_wrapper=dict(optimizer=dict(type='SGD', lr=0.1)),
        auto_scale_lr=dict(enable=False, base_batch_size=8),
        default_hooks=dict(total_batch=dict(type='GaussianLSSTotalBatchHook')),
        default_scope='mmdet3d')
    runner.train()
    log = (Path(runner.log_dir) / f'{Path(runner.log_dir).name}.log').read_text()
    assert 'TOTAL BATCH 2 = 1 GPU(s) x 2' in log and "recipe's 8" in log
    assert "1 iterations are 0.5 epochs of the 4 training samples at batch 2" in log
    MMLogger.get_current_instance()  # the runner's logger stays usable
