"""Evaluation refuses a checkpoint that does not fit the model (tools/test.py).

mmengine loads ``load_from`` non-strictly: a checkpoint of another config (another backbone,
other channel widths, another head) loads with a warning in the log, the unmatched layers keep
their random initialisation, and the run reports metrics of a half-random model. For
evaluation that is never wanted, so ``tools/test.py`` adds this hook: after the checkpoint is
read and before its weights go into the model, it compares the checkpoint's ``state_dict``
with the model's and stops with the keys that differ. Training keeps mmengine's behaviour
(``load_from`` for fine-tuning from a partial checkpoint is legitimate there).
"""
from __future__ import annotations

import re

from mmengine.hooks import Hook

from mmdet3d.registry import HOOKS

from .unwrap import unwrap_model

__all__ = ['GaussianLSSCheckpointMatchHook', 'checkpoint_mismatch']


def checkpoint_mismatch(checkpoint_state: dict, model_state: dict) -> dict[str, list]:
    """Keys of the model the checkpoint lacks, keys the model lacks, and shape differences
    (``(key, checkpoint shape, model shape)``); a DDP ``module.`` prefix is ignored, as
    mmengine's loader ignores it."""
    ckpt = {re.sub(r'^module\.', '', k): v for k, v in checkpoint_state.items()}
    missing = sorted(k for k in model_state if k not in ckpt)
    unexpected = sorted(k for k in ckpt if k not in model_state)
    shapes = sorted((k, tuple(ckpt[k].shape), tuple(v.shape)) for k, v in model_state.items()
                    if k in ckpt and hasattr(ckpt[k], 'shape')
                    and tuple(ckpt[k].shape) != tuple(v.shape))
    return dict(missing=missing, unexpected=unexpected, shapes=shapes)


@HOOKS.register_module()
class GaussianLSSCheckpointMatchHook(Hook):
    """Stops (ValueError) when the loaded checkpoint does not fit the model exactly."""

    priority = 'VERY_HIGH'

    def after_load_checkpoint(self, runner, checkpoint: dict) -> None:
        model = unwrap_model(runner.model)
        state = checkpoint.get('state_dict', checkpoint)
        diff = checkpoint_mismatch(state, model.state_dict())
        if not any(diff.values()):
            return
        parts = []
        if diff['missing']:
            parts.append(f'{len(diff["missing"])} model tensors are not in the checkpoint '
                         f'(e.g. {diff["missing"][:3]})')
        if diff['unexpected']:
            parts.append(f'{len(diff["unexpected"])} checkpoint tensors have no place in the '
                         f'model (e.g. {diff["unexpected"][:3]})')
        if diff['shapes']:
            parts.append(f'{len(diff["shapes"])} shapes differ (e.g. '
                         + ', '.join(f'{k}: checkpoint {a}, model {b}'
                                     for k, a, b in diff['shapes'][:3]) + ')')
        raise ValueError(f'the checkpoint {runner.cfg.get("load_from")} does not fit the model '
                         f'of this config: ' + '; '.join(parts) + '. Was it trained with '
                         'another config? (An authors\' checkpoint needs '
                         'tools/model_converters/convert_official_checkpoint.py first.)')
