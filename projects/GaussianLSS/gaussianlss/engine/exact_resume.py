"""Exact resume: a run killed after any checkpoint and resumed with ``--resume`` ends with
the weights of an uninterrupted run, to the bit on the same machine (docs/reliability.md).

The random state of training lives in three places; each is made a function of what the
checkpoint already holds (``meta.seed``, ``meta.epoch``, ``meta.iter``), so nothing has to be
carried from the killed process:

* the augmentation in the data-loader workers: per-sample seeds from (seed, epoch, index)
  (``GaussianLSSSeededSampler`` + ``SeededSamplesMixin``, datasets/seeded_samples.py);
* the main process (GridMask's numpy draws, dropout, the query heads' denoising noise, any
  ``torch.rand``): :class:`GaussianLSSIterSeedHook` seeds Python ``random``, numpy and torch
  (CPU and CUDA) from (seed, iteration) before every training iteration. Saving the
  generator states in the checkpoint instead would not be enough: between the checkpoint and
  the next iteration an uninterrupted run draws from them where a resumed one does not
  (validation, a new data-loader iterator draws its base seed from torch's generator);
* the position in the epoch: mmengine's ``EpochBasedTrainLoop`` restarts a resumed epoch from
  its first batch, which after a mid-epoch checkpoint trains those batches twice and runs
  the epoch long. :class:`GaussianLSSEpochBasedTrainLoop` starts it at the checkpoint's batch
  instead (the sampler skips the trained indices; nothing is loaded for them).

:class:`GaussianLSSIterCheckpointHook` saves ``iter_<N>.pth`` every ``interval`` iterations
beside the epoch checkpoints, keeping its own last few: a cap on the work a crash costs.
"""
from __future__ import annotations

from mmengine.hooks import CheckpointHook, Hook
from mmengine.logging import print_log
from mmengine.runner import EpochBasedTrainLoop

from mmdet3d.registry import HOOKS, LOOPS

from ..datasets.seeded_samples import derive_seed, seed_everything

__all__ = ['GaussianLSSEpochBasedTrainLoop', 'GaussianLSSIterSeedHook',
           'GaussianLSSIterCheckpointHook']

_ITERS_PER_EPOCH = 'gaussianlss_train_iters_per_epoch'  # message-hub key (saved in checkpoints)


@LOOPS.register_module()
class GaussianLSSEpochBasedTrainLoop(EpochBasedTrainLoop):
    """``EpochBasedTrainLoop`` that resumes a mid-epoch checkpoint at its batch.

    A checkpoint saved after iteration ``iter`` of epoch ``epoch`` (``iter_<N>.pth`` of an
    iteration ``CheckpointHook``) leaves ``iter - epoch * len(dataloader)`` batches of that
    epoch trained; the resumed epoch starts after them, with the batch indices the hooks would
    have seen. The sampler skips their indices (``skip_next`` of ``GaussianLSSSeededSampler``);
    with another sampler, or a custom batch sampler, the loop loads and drops those batches. After an epoch checkpoint,
    and without a resume, it is mmengine's loop.

    The number of iterations per epoch is kept in the message hub (so in every checkpoint);
    resuming a mid-epoch checkpoint with another one (batch size, number of GPUs, dataset)
    stops with an error rather than training a different schedule.
    """

    def run(self):
        hub = self.runner.message_hub
        saved = hub.get_info(_ITERS_PER_EPOCH)
        per_epoch = len(self.dataloader)
        if (saved is not None and saved != per_epoch
                and self._iter != self._epoch * per_epoch):
            raise ValueError(
                f'resuming a mid-epoch checkpoint (epoch {self._epoch + 1}, iteration '
                f'{self._iter}) trained with {saved} iterations per epoch, and this run has '
                f'{per_epoch} (another batch size, number of GPUs or dataset); resume an '
                'epoch checkpoint (epoch_<N>.pth) instead')
        hub.update_info(_ITERS_PER_EPOCH, per_epoch)
        return super().run()

    def run_epoch(self) -> None:
        start = self._iter - self._epoch * len(self.dataloader)
        if not 0 <= start <= len(self.dataloader):
            raise ValueError(
                f'iteration {self._iter} is not in epoch {self._epoch + 1} of '
                f'{len(self.dataloader)} iterations: the checkpoint comes from another '
                'schedule')
        self.runner.call_hook('before_train_epoch')  # DistSamplerSeedHook: set_epoch
        self.runner.model.train()
        batches = self.dataloader
        if start:
            print_log(f'Resuming epoch {self._epoch + 1} at its batch {start} of '
                      f'{len(self.dataloader)}', logger='current')
            sampler = getattr(self.dataloader.batch_sampler, 'sampler', self.dataloader.sampler)
            batch_size = self.dataloader.batch_size  # None with a custom batch sampler
            if hasattr(sampler, 'skip_next') and batch_size is not None:
                sampler.skip_next(start * batch_size)
            else:  # another sampler or batch sampler: load and drop the trained batches
                batches = iter(self.dataloader)
                for _ in range(start):
                    next(batches)
        for idx, data_batch in enumerate(batches, start=start):
            self.run_iter(idx, data_batch)
        self.runner.call_hook('after_train_epoch')
        self._epoch += 1


@HOOKS.register_module()
class GaussianLSSIterSeedHook(Hook):
    """Seed Python ``random``, numpy's global generator and torch (CPU, CUDA) from
    ``derive_seed(runner.seed, 'train_iter', runner.iter)`` before every training iteration,
    so the main process's draws (GridMask, dropout, noise in the heads) depend on the
    iteration alone, not on what ran before it in this process (see the module docstring).

    ``runner.seed`` is ``randomness.seed`` (plus the rank with ``diff_rank_seed``), which
    mmengine keeps in the checkpoint and restores on resume.
    """

    priority = 'VERY_HIGH'

    def before_train_iter(self, runner, batch_idx: int, data_batch=None) -> None:
        seed_everything(derive_seed(runner.seed, 'train_iter', runner.iter))


@HOOKS.register_module()
class GaussianLSSIterCheckpointHook(CheckpointHook):
    """Iteration checkpoints (``iter_<N>.pth``) beside the epoch ones of the default
    ``CheckpointHook``.

    mmengine's ``CheckpointHook`` keeps the steps of the checkpoints it may delete under one
    message-hub key (``keep_ckpt_ids``), so a second one would delete the first one's files;
    this one keeps its own (``gaussianlss_iter_keep_ckpt_ids``). Like every checkpoint hook it
    points ``<work_dir>/last_checkpoint`` at what it saved, so ``--resume`` without a path takes
    the newest checkpoint of either kind. The optimizer and schedulers are saved (a full resume
    point); no best checkpoint and no publishing.

    Args:
        interval: save every ``interval`` training iterations; -1 (or 0): never (how a config
            turns off ``default_hooks.iter_checkpoint``: mmengine takes ``None`` only for
            the hooks it defines).
        max_keep_ckpts: how many of its checkpoints to keep (older ones are deleted).
        **kwargs: other ``CheckpointHook`` arguments (``out_dir``, ``save_begin``, ...).
    """

    priority = 'VERY_LOW'
    _KEEP_KEY = 'gaussianlss_iter_keep_ckpt_ids'

    def __init__(self, interval: int, max_keep_ckpts: int = 2, **kwargs) -> None:
        for key in ('by_epoch', 'save_best', 'save_last', 'published_keys'):
            if key in kwargs:
                raise ValueError(f'GaussianLSSIterCheckpointHook: {key} is not an option '
                                 '(iteration checkpoints; the epoch CheckpointHook keeps the '
                                 'last and the best)')
        kwargs.setdefault('filename_tmpl', 'iter_{}.pth')
        super().__init__(interval=interval, by_epoch=False, max_keep_ckpts=max_keep_ckpts,
                         save_last=False, **kwargs)

    def before_train(self, runner) -> None:
        keep, self.max_keep_ckpts = self.max_keep_ckpts, 0  # the base class's pruning: off
        try:
            super().before_train(runner)
        finally:
            self.max_keep_ckpts = keep
        for hook in runner.hooks if self.interval > 0 else ():
            if (hook is not self and isinstance(hook, CheckpointHook) and not hook.by_epoch
                    and hook.filename_tmpl == self.filename_tmpl):
                raise ValueError(
                    f'GaussianLSSIterCheckpointHook and {type(hook).__name__} both save '
                    f'{self.filename_tmpl} and would delete each other\'s files: the config '
                    'already saves iteration checkpoints, so set '
                    'default_hooks.iter_checkpoint=None')
        ids = list(runner.message_hub.get_info(self._KEEP_KEY) or [])
        if self.max_keep_ckpts > 0:
            while len(ids) > self.max_keep_ckpts:
                self._remove(ids.pop(0))
        self.keep_ckpt_ids = ids

    def _remove(self, step: int) -> None:
        from mmengine.dist import is_main_process

        path = self.file_backend.join_path(self.out_dir, self.filename_tmpl.format(step))
        if is_main_process() and self.file_backend.isfile(path):
            self.file_backend.remove(path)

    def _save_checkpoint_with_step(self, runner, step, meta):
        if self.max_keep_ckpts > 0 and (not self.keep_ckpt_ids or self.keep_ckpt_ids[-1] != step):
            if len(self.keep_ckpt_ids) >= self.max_keep_ckpts:
                self._remove(self.keep_ckpt_ids.pop(0))
            self.keep_ckpt_ids.append(step)
            runner.message_hub.update_info(self._KEEP_KEY, list(self.keep_ckpt_ids))
        keep, self.max_keep_ckpts = self.max_keep_ckpts, 0  # saved as the base class does
        try:
            super()._save_checkpoint_with_step(runner, step, meta)
        finally:
            self.max_keep_ckpts = keep
