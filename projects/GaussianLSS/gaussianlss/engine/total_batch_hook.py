"""Say at start-up when the run's total batch is not the recipe's.

The configs give a batch per GPU (``train_dataloader.batch_size``) and their recipe's total
batch (``auto_scale_lr.base_batch_size``: 8 for the paper's and the authors' runs, 4 per GPU x
2 GPUs). The total of a run is ``world_size x batch_size``, so only one GPU count reproduces
the recipe; with another one the learning rate stays the recipe's (mmengine scales it by
``total / base_batch_size`` only with ``auto_scale_lr.enable=True``, ``tools/train.py
--auto-scale-lr``) and an iteration-based schedule (360,000 steps in the ``_official``
configs) covers a different number of epochs. Nothing in mmengine says so. This hook logs, when
training starts:

* total == base: one line that the run has the recipe's total batch;
* total != base, ``auto_scale_lr.enable`` False: a loud warning with both numbers, the epochs
  an iteration-based schedule then covers, and the three ways out (the recipe's GPU count, a
  per-GPU batch of ``base / world_size``, or ``--auto-scale-lr``);
* total != base, ``auto_scale_lr.enable`` True: a warning that the learning rate was scaled by
  ``total / base`` (mmengine did it, not this hook) and that the run is no longer the recipe.

A config without ``auto_scale_lr.base_batch_size`` has no recipe: the hook says nothing. It is
one of the default hooks of ``configs/_base_/default_runtime.py`` (``default_hooks.total_batch``),
switched off (``enabled=False``) in ``configs/_base_/cpu_runtime.py``: the CPU quickstarts run
their own small batches, not a recipe's (mmengine does not take ``None`` to remove a default
hook it does not define itself).
"""
from __future__ import annotations

from mmengine.dist import get_world_size
from mmengine.hooks import Hook

from mmdet3d.registry import HOOKS

__all__ = ['GaussianLSSTotalBatchHook', 'total_batch_report']


def _get(cfg, key, default=None):
    if cfg is None:
        return default
    if isinstance(cfg, dict):
        return cfg.get(key, default)
    return getattr(cfg, key, default)


def total_batch_report(world_size: int, batch_size: int, base_batch_size: int | None,
                       scale_enabled: bool, max_iters: int | None = None,
                       dataset_len: int | None = None) -> tuple[str, str] | None:
    """``(level, message)`` for a run's total batch against its recipe, or None without one.

    ``level`` is ``'info'`` when the totals agree, else ``'warning'``.
    """
    if not base_batch_size:
        return None
    total = int(world_size) * int(batch_size)
    base = int(base_batch_size)
    if total == base:
        return 'info', (f'total batch {total} = {world_size} GPU(s) x {batch_size}: the '
                        f"recipe's total batch (auto_scale_lr.base_batch_size={base})")
    epochs = ''
    if max_iters and dataset_len:
        epochs = (f' {max_iters:,} iterations are {max_iters * total / dataset_len:.1f} epochs '
                  f'of the {dataset_len:,} training samples at batch {total}, '
                  f'{max_iters * base / dataset_len:.1f} at the recipe\'s {base}.')
    bar = '!' * 96
    if scale_enabled:
        body = (f'TOTAL BATCH {total} = {world_size} GPU(s) x {batch_size} differs from the '
                f"recipe's {base} (auto_scale_lr.base_batch_size). auto_scale_lr.enable=True: "
                f'mmengine scaled the learning rate by {total}/{base} = {total / base:g}; this '
                f'is not the recipe\'s run.{epochs}')
    else:
        per_gpu = f'{base // world_size}' if base % world_size == 0 else None
        fixes = [f'train on {base // batch_size} GPU(s)' if base % batch_size == 0 else None,
                 f'--cfg-options train_dataloader.batch_size={per_gpu}' if per_gpu else None,
                 'tools/train.py --auto-scale-lr (scales the learning rate by the total, '
                 'a different recipe)']
        body = (f'TOTAL BATCH {total} = {world_size} GPU(s) x {batch_size} differs from the '
                f"recipe's {base} (auto_scale_lr.base_batch_size); the learning rate is NOT "
                f'scaled (auto_scale_lr.enable=False), so this run is not the recipe\'s.'
                f'{epochs} For the recipe: ' + '; or '.join(f for f in fixes if f) + '.')
    return 'warning', f'\n{bar}\n{body}\n{bar}'


@HOOKS.register_module()
class GaussianLSSTotalBatchHook(Hook):
    """Log in ``before_train`` whether ``world_size x train_dataloader.batch_size`` equals
    ``auto_scale_lr.base_batch_size`` (a loud warning when not; see the module docstring).

    Args:
        enabled: False: say nothing (the CPU quickstarts' runtime).
    """

    priority = 'VERY_LOW'

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = bool(enabled)

    def before_train(self, runner) -> None:
        if not self.enabled:
            return
        from mmengine.runner import IterBasedTrainLoop

        cfg = getattr(runner, 'cfg', None)
        # what mmengine's Runner.scale_lr reads: its auto_scale_lr and the per-GPU batch
        auto = getattr(runner, 'auto_scale_lr', None) or _get(cfg, 'auto_scale_lr')
        base = _get(auto, 'base_batch_size')
        loader = getattr(runner, 'train_dataloader', None)
        batch = getattr(loader, 'batch_size', None)
        if not isinstance(batch, int):
            batch = _get(_get(cfg, 'train_dataloader'), 'batch_size')
        if not base or batch is None:
            return
        world = getattr(runner, 'world_size', None) or get_world_size()
        loop = getattr(runner, 'train_loop', None)
        iter_based = isinstance(loop, IterBasedTrainLoop) or \
            _get(_get(cfg, 'train_cfg'), 'type') == 'IterBasedTrainLoop'
        max_iters = getattr(loop, 'max_iters', None) if iter_based else None
        dataset_len = None
        try:
            dataset_len = len(loader.dataset)
        except Exception:  # a loop without a sized dataset: no epoch count
            pass
        report = total_batch_report(world, batch, base, bool(_get(auto, 'enable', False)),
                                    max_iters, dataset_len)
        if report is None:
            return
        level, msg = report
        getattr(runner.logger, level)(f'GaussianLSSTotalBatchHook: {msg}')
