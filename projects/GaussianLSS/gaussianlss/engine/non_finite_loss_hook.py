"""What a training step with a NaN/Inf loss does: stop with the loss terms, or skip the step.

mmengine 0.10.7 does nothing about it: ``OptimWrapper.update_params`` back-propagates a NaN
loss and the optimizer writes NaN into every weight; the run goes on logging ``loss: nan``
(and saving NaN checkpoints) until someone looks. Its one option, ``clip_grad=dict(...,
error_if_nonfinite=True)``, stops on the gradient norm without the iteration or the loss
terms, after the step of an ``AmpOptimWrapper`` had already been decided. mmdet's
``CheckInvalidLossHook`` asserts after the step, when the weights are already NaN.

This hook checks the total loss before the optimizer step of every iteration, so a bad step
never reaches the weights:

* default (``skip_step=False``): the step is not applied and the run stops with a
  ``FloatingPointError`` naming the iteration and the loss terms that are non-finite (the
  weights are those of the previous iteration);
* ``skip_step=True``: the step is not applied, a warning names the iteration and the terms,
  and training goes on; a count of skipped steps is logged. ``max_consecutive_skips`` steps
  in a row stop the run anyway (the model or the learning rate, not one sample, is broken).

Where it acts: the loss terms are known only after ``train_step`` returns them, the step is
taken inside it (``optim_wrapper.update_params``, in ``BaseModel.train_step`` and in
mmengine's DDP wrapper alike). So the hook wraps the ``update_params`` of the runner's optim
wrapper(s) when training starts (any wrapper type, ``AmpOptimWrapper`` included), where it
sees the total loss and can withhold the step, and names the terms in ``after_train_iter``
from the returned log variables. With several ranks the decision is all-reduced, so every
rank skips (or stops at) the same step; the gradients are still back-propagated on a bad
step, which keeps DDP's gradient synchronisation and gradient accumulation in step, and then
zeroed.

It is one of the default hooks of ``configs/_base_/default_runtime.py``
(``default_hooks.non_finite_loss``); skip instead of stopping with
``--cfg-options default_hooks.non_finite_loss.skip_step=True``.
"""
from __future__ import annotations

import logging
import math

import torch
from mmengine.dist import all_reduce, get_world_size
from mmengine.hooks import Hook
from mmengine.optim import OptimWrapperDict

from mmdet3d.registry import HOOKS

__all__ = ['GaussianLSSNonFiniteLossHook']


def _finite_on_all_ranks(loss: torch.Tensor) -> bool:
    bad = (~torch.isfinite(loss.detach())).any().float().reshape(1)
    if get_world_size() > 1:
        all_reduce(bad)  # sum over the ranks
    return bool(bad.item() == 0)


def _as_float(value) -> float:
    if isinstance(value, torch.Tensor):
        return float(value.detach().float().mean())
    return float(value)


@HOOKS.register_module()
class GaussianLSSNonFiniteLossHook(Hook):
    """Stop at (default) or skip an optimizer step whose loss is NaN or Inf.

    Args:
        skip_step: skip the step and go on instead of stopping.
        max_consecutive_skips: with ``skip_step``, stop after this many bad steps in a row.

    Attributes:
        skipped_steps: steps skipped since the run (or resume) started.
    """

    # after RuntimeInfoHook (VERY_HIGH), before the logger and the checkpoint hooks, so that
    # a run that stops saves no checkpoint of the bad iteration
    priority = 'ABOVE_NORMAL'

    def __init__(self, skip_step: bool = False, max_consecutive_skips: int = 20) -> None:
        if int(max_consecutive_skips) < 1:
            raise ValueError(f'max_consecutive_skips must be >= 1, got {max_consecutive_skips}')
        self.skip_step = bool(skip_step)
        self.max_consecutive_skips = int(max_consecutive_skips)
        self.skipped_steps = 0
        self._consecutive = 0
        self._bad_iter = False     # a non-finite loss in the current iteration
        self._poisoned: set = set()  # wrappers whose accumulated gradients hold a bad step

    def before_train(self, runner) -> None:
        wrapper = runner.optim_wrapper
        wrappers = wrapper.values() if isinstance(wrapper, OptimWrapperDict) else [wrapper]
        for w in wrappers:
            self._guard(w)

    def _guard(self, wrapper) -> None:
        if getattr(wrapper, '_gaussianlss_non_finite_guard', None) is self:
            return  # train() called again on the same runner
        original = type(wrapper).update_params.__get__(wrapper)
        key = id(wrapper)

        def update_params(loss, step_kwargs=None, zero_kwargs=None):
            if not _finite_on_all_ranks(loss):
                self._bad_iter = True
                self._poisoned.add(key)
            if key not in self._poisoned:
                return original(loss, step_kwargs=step_kwargs, zero_kwargs=zero_kwargs)
            # back-propagate anyway (DDP's all-reduce and the accumulation counter expect
            # it), then drop the gradients instead of stepping
            wrapper.backward(wrapper.scale_loss(loss))
            if wrapper.should_update():
                wrapper.zero_grad(**(zero_kwargs or {}))
                self._poisoned.discard(key)

        wrapper.update_params = update_params
        wrapper._gaussianlss_non_finite_guard = self

    def after_train_iter(self, runner, batch_idx: int, data_batch=None, outputs=None) -> None:
        if not self._bad_iter:
            self._consecutive = 0
            return
        self._bad_iter = False
        terms = {k: _as_float(v) for k, v in (outputs or {}).items()}
        bad = {k: v for k, v in terms.items() if not math.isfinite(v)}
        where = f'iteration {runner.iter + 1} (epoch {runner.epoch + 1}; 1-based, as in the log)'
        what = (f'non-finite loss terms {bad}' if bad else
                'a non-finite loss on another rank (this rank\'s terms are finite)')
        if not self.skip_step:
            raise FloatingPointError(
                f'{what} at {where}; all terms: {terms}. The step was not applied: the weights '
                'are those of the iteration before. Lower the learning rate or check the data '
                '(e.g. a degenerate box) and resume from the last checkpoint, or skip such '
                'steps with --cfg-options default_hooks.non_finite_loss.skip_step=True')
        self.skipped_steps += 1
        self._consecutive += 1
        runner.message_hub.update_info('non_finite_steps_skipped', self.skipped_steps)
        if self._consecutive >= self.max_consecutive_skips:
            raise FloatingPointError(
                f'{self._consecutive} steps in a row had a non-finite loss (max_consecutive_'
                f'skips={self.max_consecutive_skips}), the last at {where}: {what}; the model '
                'or the learning rate is broken, not one batch')
        runner.logger.log(logging.WARNING,
                          f'{what} at {where}: the step is skipped ({self.skipped_steps} '
                          'skipped in this run)')
