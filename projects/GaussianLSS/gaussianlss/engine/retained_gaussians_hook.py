r"""Per-epoch statistics of the Gaussians that GaussianLSS's opacity threshold keeps.

Every training iteration the model logs, with its losses, the view transformer's number of
candidate Gaussians ``n`` (``vt_num_gaussians``: one per feature pixel of every view of the
batch) and the number ``r`` with opacity above ``opacity_threshold`` (the ones splatted,
``vt_num_gaussians_retained``); the hook reads them from the iteration's outputs (the log
variables ``train_step`` returns) and the batch size ``B`` from its data samples. Over the
``I`` iterations of an epoch (and all ranks) it reports

.. math::
    \bar f = \frac{1}{I} \sum_i \frac{r_i}{n_i}, \qquad
    \bar r = \frac{1}{I} \sum_i \frac{r_i}{B_i}, \qquad \bar n = \frac{1}{I} \sum_i
    \frac{n_i}{B_i}

(mean retained fraction, mean retained and candidate Gaussians per sample, ``B_i`` the batch
size), as one JSON line per epoch in ``<work_dir>/retained_gaussians.jsonl`` and in the log;
``tools/analysis_tools/plot_retained_gaussians.py`` plots the file.
"""
from __future__ import annotations

import json
import os.path as osp
from typing import Any

import torch
from mmdet3d.registry import HOOKS
from mmengine.dist import all_reduce, is_main_process
from mmengine.hooks import Hook

from .unwrap import unwrap_model

__all__ = ['GaussianLSSRetainedGaussiansHook', 'find_view_transform', 'logged_counts',
           'batch_size']


def find_view_transform(model: Any, attr: str = 'view_transform') -> Any:
    """The view transformer of a (possibly DDP-wrapped) model, or None."""
    return getattr(unwrap_model(model), attr, None)


def logged_counts(outputs: Any) -> tuple[float, float] | None:
    """``(r, n)``: ``vt_num_gaussians_retained`` and ``vt_num_gaussians`` of a training
    iteration's outputs (the log variables, tensors or numbers), or None without them."""
    if not isinstance(outputs, dict):
        return None
    values = [outputs.get(k) for k in ('vt_num_gaussians_retained', 'vt_num_gaussians')]
    if any(v is None for v in values):
        return None
    return tuple(float(v.item() if isinstance(v, torch.Tensor) else v) for v in values)


def batch_size(data_batch: Any) -> int:
    """Number of samples of a collated batch (its ``data_samples``; 1 when it has none)."""
    samples = data_batch.get('data_samples') if isinstance(data_batch, dict) else None
    return len(samples) if samples is not None and len(samples) > 0 else 1


@HOOKS.register_module()
class GaussianLSSRetainedGaussiansHook(Hook):
    """Log the mean fraction and count of Gaussians kept by the opacity threshold per epoch.

    Add it with ``custom_hooks = [dict(type='GaussianLSSRetainedGaussiansHook')]``. Models
    whose view transformer reports no retention (the LSS baseline), or that do not log it
    (``GaussianLSSBEVFusionCamera``: upstream's losses), give no lines.

    Args:
        out_file: JSON lines file name, relative to the work dir (or absolute).
        view_transform_attr: attribute of the model holding the view transformer.
    """

    priority = 'LOW'

    def __init__(self, out_file: str = 'retained_gaussians.jsonl',
                 view_transform_attr: str = 'view_transform') -> None:
        if not out_file:
            raise ValueError('GaussianLSSRetainedGaussiansHook: out_file must not be empty')
        self.out_file = out_file
        self.view_transform_attr = view_transform_attr
        self._reset()

    def _reset(self) -> None:
        # sums of fraction, retained per sample, candidates per sample, iterations
        self._sums = [0.0, 0.0, 0.0, 0.0]

    def out_path(self, runner) -> str:
        """The JSON lines file of ``runner``."""
        return self.out_file if osp.isabs(self.out_file) else osp.join(runner.work_dir,
                                                                       self.out_file)

    def before_train_epoch(self, runner) -> None:
        self._reset()

    def after_train_iter(self, runner, batch_idx: int, data_batch: Any = None,
                         outputs: Any = None) -> None:
        counts = logged_counts(outputs)
        if counts is None:
            return  # a view transformer without Gaussians (LSS), or nothing logged
        retained, total = counts
        batch = batch_size(data_batch)
        self._sums[0] += retained / max(total, 1.0)
        self._sums[1] += retained / batch
        self._sums[2] += total / batch
        self._sums[3] += 1.0

    def after_train_epoch(self, runner) -> None:
        sums = torch.tensor(self._sums, dtype=torch.float64)
        if torch.distributed.is_available() and torch.distributed.is_initialized() and \
                torch.distributed.get_backend() == 'nccl':
            sums = sums.cuda()
        all_reduce(sums, op='sum')  # no-op without a process group
        sums = sums.cpu().tolist()
        iters = sums[3]
        if iters == 0:
            return
        vt = find_view_transform(runner.model, self.view_transform_attr)
        record = dict(epoch=runner.epoch + 1, iter=runner.iter,
                      retained_fraction=sums[0] / iters,
                      retained_per_sample=sums[1] / iters,
                      gaussians_per_sample=sums[2] / iters, iterations=int(iters),
                      opacity_threshold=float(getattr(vt, 'opacity_threshold', float('nan'))))
        runner.logger.info(
            f"Epoch {record['epoch']}: the opacity threshold "
            f"{record['opacity_threshold']:g} kept {100 * record['retained_fraction']:.2f} % "
            f"of the Gaussians ({record['retained_per_sample']:.0f} of "
            f"{record['gaussians_per_sample']:.0f} per sample, mean of {int(iters)} "
            'iterations over all ranks)')
        if is_main_process():
            with open(self.out_path(runner), 'a') as f:
                f.write(json.dumps(record) + '\n')
