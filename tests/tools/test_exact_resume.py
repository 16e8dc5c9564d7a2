"""Exact resume (docs/reliability.md, "Resuming a killed run"): a training run killed after a
checkpoint and resumed with ``tools/train.py --resume`` ends with the weights and optimizer
state of an uninterrupted run, to the bit.

The tiny synthetic set, 3 training samples at batch 1 (3 iterations an epoch), 3 epochs, a
validation after epoch 2, epoch checkpoints (the last 2 kept) and iteration checkpoints every
2 iterations (the last 3 kept). The
runs are ``tools/train.py``'s ``main`` in this process (a fresh process per run costs ~30 s of
imports here); the kill is an exception from a hook right after an iteration (its checkpoints
written) that ends ``runner.train()`` with nothing saved after it, in a run with the same
config and schedule as the uninterrupted one. tests/tools/test_dist_train_faults.py kills
real processes.

* killed after iteration 7 (epoch 3): ``--resume`` takes ``epoch_2.pth``;
* killed after iteration 5: ``--resume`` takes ``iter_4.pth``, one batch into epoch 2, and
  trains that epoch from its second batch (mid-epoch resume).

The uninterrupted run loads with one persistent worker process; the mid-epoch runs load in
the main process (``num_workers=0``), so the test also shows that the data stream does not
depend on the worker processes. With mmengine's sampler and loop (before per-sample seeding)
the epoch-checkpoint resume ended 0.31 away from the uninterrupted run.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from tool_test_helpers import write_tiny_config

RESUME_CFG = '''_base_ = {base!r}
train_dataloader = dict(num_workers={workers}, persistent_workers={persistent})
train_cfg = dict(val_interval=2)
default_hooks = dict(
    checkpoint=dict(interval=1, max_keep_ckpts=2),
    iter_checkpoint=dict(type='GaussianLSSIterCheckpointHook', interval=2, max_keep_ckpts=3))
'''
KILLED_CFG = '''_base_ = {base!r}
custom_hooks = [dict(type='GaussianLSSRetainedGaussiansHook'),
                dict(type='_ExactResumeTestKill', after_iter={after}, priority='LOWEST')]
'''


class _Killed(BaseException):
    """Not an ``Exception``: nothing on the way out may catch it."""


@pytest.fixture(scope='module', autouse=True)
def _kill_hook():
    from mmdet3d.registry import HOOKS
    from mmengine.hooks import Hook

    @HOOKS.register_module(name='_ExactResumeTestKill', force=True)
    class _ExactResumeTestKill(Hook):
        """Ends the run right after training iteration ``after_iter`` (after the checkpoint
        hooks: priority LOWEST)."""

        def __init__(self, after_iter: int) -> None:
            self.after_iter = after_iter

        def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None) -> None:
            if runner.iter + 1 == self.after_iter:
                raise _Killed(self.after_iter)


def _config(tmp: Path, root: Path, workers: int) -> Path:
    base = write_tiny_config(tmp / 'tiny_base.py', root, epochs=3, train=3, val=1)
    path = tmp / f'tiny_resume_w{workers}.py'
    path.write_text(RESUME_CFG.format(base=str(base), workers=workers, persistent=workers > 0))
    return path


def _train(cfg: Path, work: Path, *args: str, kill_after: int | None = None):
    from tools import train as train_tool

    if kill_after is not None:
        killed = cfg.with_name(f'{cfg.stem}_killed{kill_after}.py')
        killed.write_text(KILLED_CFG.format(base=str(cfg), after=kill_after))
        with pytest.raises(_Killed):
            train_tool.main([str(killed), '--work-dir', str(work), *args])
        return None
    return train_tool.main([str(cfg), '--work-dir', str(work), *args])


def _final(work: Path) -> dict:
    import torch

    return torch.load(work / 'epoch_3.pth', map_location='cpu')


def _assert_bitwise_equal(resumed: dict, reference: dict) -> None:
    import torch

    assert resumed['meta']['iter'] == reference['meta']['iter'] == 9
    a, b = resumed['state_dict'], reference['state_dict']
    assert a.keys() == b.keys() and len(a) > 50
    differ = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differ, f'{len(differ)} tensors differ, e.g. {differ[:3]}: max |diff| ' \
        f'{max(float((a[k].double() - b[k].double()).abs().max()) for k in differ):.3g}'
    sa, sb = resumed['optimizer']['state'], reference['optimizer']['state']
    assert sa.keys() == sb.keys()
    for p in sa:
        for name, value in sa[p].items():
            assert torch.equal(value, sb[p][name]), f'optimizer state {p}.{name} differs'


@pytest.mark.slow  # five tiny training runs of 9 iterations: ~1.5 min on 2 busy cores
def test_killed_runs_resume_to_the_uninterrupted_weights(tiny_nuscenes_root, tmp_path, caplog):
    cfg1 = _config(tmp_path, tiny_nuscenes_root, workers=1)
    cfg0 = _config(tmp_path, tiny_nuscenes_root, workers=0)
    reference = tmp_path / 'uninterrupted'
    _train(cfg1, reference)
    ref = _final(reference)

    # killed in epoch 3: the newest checkpoint is epoch_2.pth
    work = tmp_path / 'killed_epoch'
    _train(cfg1, work, kill_after=7)
    assert not (work / 'epoch_3.pth').exists()
    assert (work / 'last_checkpoint').read_text().endswith('epoch_2.pth')
    _train(cfg1, work, '--resume')
    _assert_bitwise_equal(_final(work), ref)

    # killed one batch after iter_4.pth, which is one batch into epoch 2
    work = tmp_path / 'killed_mid_epoch'
    _train(cfg0, work, kill_after=5)
    assert (work / 'last_checkpoint').read_text().endswith('iter_4.pth')
    runner = _train(cfg0, work, '--resume')
    log = Path(runner.log_dir, f'{runner.timestamp}.log').read_text()
    assert 'Resuming epoch 2 at its batch 1 of 3' in log
    _assert_bitwise_equal(_final(work), ref)
    # each checkpoint hook kept its own last files (3 and 2), across the resume
    assert {p.name for p in work.glob('*.pth')} == {'iter_4.pth', 'iter_6.pth', 'iter_8.pth',
                                                   'epoch_2.pth', 'epoch_3.pth'}
