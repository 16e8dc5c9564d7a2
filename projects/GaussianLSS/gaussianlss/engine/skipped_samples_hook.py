"""Count in the training log the samples that ``skip_bad_samples`` left out.

The dataset (:class:`..datasets.GaussianLSSNuScenesDataset` with ``skip_bad_samples=True``)
skips an unreadable sample inside a dataloader worker, where a counter would stay: it logs the
sample there and hands it on in the metainfo (``skipped_samples``) of the next sample it
delivers. This hook, in the main process, adds them up from each batch and logs per epoch
how many were skipped (summed over the ranks) and which. It is one of the default hooks of
``configs/_base_/default_runtime.py``; with ``skip_bad_samples`` off it never finds any and
logs nothing.
"""
from __future__ import annotations

import logging

from mmengine.dist import all_gather_object, get_world_size
from mmengine.hooks import Hook

from mmdet3d.registry import HOOKS

from ..datasets.nuscenes_dataset import SKIPPED_SAMPLES_KEY

__all__ = ['GaussianLSSSkippedSamplesHook', 'skipped_in_batch']

# how many skipped samples the epoch summary lists by name
_LISTED = 20


def skipped_in_batch(data_batch) -> list[dict]:
    """The skipped-sample records carried by the data samples of one collated batch."""
    if not isinstance(data_batch, dict):
        return []
    out = []
    for sample in data_batch.get('data_samples') or []:
        meta = getattr(sample, 'metainfo', None)
        if meta is None and isinstance(sample, dict):
            meta = sample
        out.extend((meta or {}).get(SKIPPED_SAMPLES_KEY) or [])
    return out


@HOOKS.register_module()
class GaussianLSSSkippedSamplesHook(Hook):
    """Log per epoch the number of training samples skipped as unreadable.

    Attributes:
        epoch_skipped: records (``index``, ``token``, ``error``) of this rank in this epoch.
        total_skipped: skipped samples of all ranks since the run (or resume) started.
    """

    priority = 'BELOW_NORMAL'

    def __init__(self) -> None:
        self.epoch_skipped: list[dict] = []
        self.total_skipped = 0

    def before_train_epoch(self, runner) -> None:
        self.epoch_skipped = []

    def after_train_iter(self, runner, batch_idx: int, data_batch=None, outputs=None) -> None:
        self.epoch_skipped.extend(skipped_in_batch(data_batch))

    def after_train_epoch(self, runner) -> None:
        # every rank takes part in the gather, also those that skipped nothing
        records = self.epoch_skipped
        if get_world_size() > 1:
            records = [r for part in all_gather_object(records) for r in part]
        if not records:
            return
        self.total_skipped += len(records)
        runner.message_hub.update_info('skipped_samples_total', self.total_skipped)
        listed = '; '.join(f"sample {r['index']} ({r['error']})" for r in records[:_LISTED])
        more = f'; and {len(records) - _LISTED} more' if len(records) > _LISTED else ''
        runner.logger.log(
            logging.WARNING,
            f'skip_bad_samples: {len(records)} unreadable training samples were skipped in '
            f'epoch {runner.epoch + 1} ({self.total_skipped} in this run): {listed}{more}')
