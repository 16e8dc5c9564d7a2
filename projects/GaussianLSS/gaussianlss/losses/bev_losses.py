"""Dense BEV losses of GaussianLSS/CVT: sigmoid focal, centerness L2, offset L1, with masks.

All three take an optional ``weight`` mask (1 = pixel counts, 0 = ignored) broadcastable to the
prediction, and average over the counted elements only:

.. math::

    L = w_{loss} \\frac{\\sum_p m_p \\ell_p}{\\max(\\sum_p m_p, \\epsilon)}

so an ignored pixel changes neither the numerator nor the denominator. The head builds the
masks (visibility filtering with :func:`visibility_valid_mask`; for the offset, optionally
restricted to the object pixels).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn
from torchvision.ops import sigmoid_focal_loss

__all__ = ['GaussianLSSFocalLoss', 'GaussianLSSCenternessLoss', 'GaussianLSSOffsetLoss',
           'visibility_valid_mask', 'check_min_visibility', 'min_visibility_for',
           'masked_mean']


def visibility_valid_mask(visibility: Tensor, min_visibility: int) -> Tensor:
    """Pixels that count for losses and metrics under visibility filtering.

    nuScenes visibility tokens 1-4 mark object pixels, 0 the background. As in the official
    GaussianLSS/CVT code, the pixels of objects whose token is below ``min_visibility`` are
    ignored; the background and more visible objects count.

    Args:
        visibility: (..., H, W) int visibility token per BEV pixel (0 outside objects).
        min_visibility: lowest token that counts; 0 or 1 keeps every pixel.

    Returns:
        (..., H, W) bool, True where the pixel counts.
    """
    if min_visibility <= 1:
        return torch.ones_like(visibility, dtype=torch.bool)
    return ~((visibility > 0) & (visibility < min_visibility))


def check_min_visibility(spec: int | Mapping[str, int], owner: str,
                         groups: Sequence[str] | None = None) -> int | dict[str, int]:
    """A validated ``min_visibility``: one token for every object group, or a dict
    ``{group: token}`` (groups it leaves out: 0, no filtering), as a model that predicts
    vehicles without and pedestrians with visibility filtering needs.

    Args:
        spec: int 0..4, or a mapping from group name to int 0..4.
        owner: the class whose argument it is, for the error message.
        groups: the groups the owner predicts; a key outside them is an error (a typo would
            otherwise switch the filtering off without a word). None: not checked.
    """
    if isinstance(spec, Mapping):
        out = {}
        for name, value in spec.items():
            if groups is not None and name not in groups:
                raise ValueError(f'{owner}: min_visibility names group {name!r}, which is not '
                                 f'among the groups {tuple(groups)}')
            out[str(name)] = _check_token(value, f'{owner}: min_visibility[{name!r}]')
        return out
    return _check_token(spec, f'{owner}: min_visibility')


def _check_token(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not 0 <= int(value) <= 4:
        raise ValueError(f'{what} must be an int 0..4, got {value!r}')
    return int(value)


def min_visibility_for(spec: int | Mapping[str, int], group: str) -> int:
    """The token of ``group`` under a :func:`check_min_visibility` result."""
    if isinstance(spec, Mapping):
        return int(spec.get(group, 0))
    return int(spec)


def masked_mean(loss: Tensor, weight: Tensor | None, eps: float = 1e-6) -> Tensor:
    """Mean of ``loss`` over the elements where ``weight`` > 0 (weighted by ``weight``).

    Args:
        loss: (...) per-element loss.
        weight: broadcastable to ``loss``, or None for a plain mean.
        eps: floor of the denominator, so an all-ignored batch gives 0, not NaN.
    """
    if weight is None:
        return loss.mean()
    weight = weight.to(loss.dtype).expand_as(loss)
    return (loss * weight).sum() / weight.sum().clamp_min(eps)


def _check_shapes(pred: Tensor, target: Tensor, name: str) -> None:
    if pred.shape != target.shape:
        raise ValueError(f'{name}: pred {tuple(pred.shape)} and target {tuple(target.shape)} '
                         'must have the same shape')


@MODELS.register_module()
class GaussianLSSFocalLoss(nn.Module):
    """Sigmoid focal loss on dense binary targets (Lin et al. 2017).

    Per element, with ``p = sigmoid(x)`` and ``p_t = p`` where the target is 1 else ``1 - p``:
    ``l = -a_t (1 - p_t)^gamma log(p_t)`` (``a_t = alpha`` / ``1 - alpha``; no alpha weighting
    when ``alpha < 0``, the setting of GaussianLSS and CVT). Computed by
    ``torchvision.ops.sigmoid_focal_loss``; soft targets in [0, 1] are allowed.

    Args:
        alpha: positive-class weight in (0, 1), or < 0 for none.
        gamma: focusing exponent >= 0 (0 gives binary cross-entropy).
        loss_weight: factor of the loss.
    """

    def __init__(self, alpha: float = -1.0, gamma: float = 2.0,
                 loss_weight: float = 1.0) -> None:
        super().__init__()
        if gamma < 0:
            raise ValueError(f'GaussianLSSFocalLoss: gamma must be >= 0, got {gamma}')
        if alpha >= 1:
            raise ValueError(f'GaussianLSSFocalLoss: alpha must be < 1 (or < 0 for none), '
                             f'got {alpha}')
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        self.loss_weight = float(loss_weight)

    def forward(self, pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
        """Args:
            pred: (B, C, H, W) logits.
            target: (B, C, H, W) targets in [0, 1].
            weight: mask broadcastable to ``pred`` (e.g. (B, C, H, W) bool), or None.

        Returns:
            Scalar loss.
        """
        _check_shapes(pred, target, 'GaussianLSSFocalLoss')
        loss = sigmoid_focal_loss(pred.float(), target.float(), alpha=self.alpha,
                                  gamma=self.gamma, reduction='none')
        return self.loss_weight * masked_mean(loss, weight)


@MODELS.register_module()
class GaussianLSSCenternessLoss(nn.Module):
    """Squared error between ``sigmoid(pred)`` and the centerness target (L2, GaussianLSS).

    ``l = (sigmoid(x) - t)^2`` per pixel, averaged over the counted pixels.

    Args:
        loss_weight: factor of the loss (2.0 in GaussianLSS).
    """

    def __init__(self, loss_weight: float = 2.0) -> None:
        super().__init__()
        self.loss_weight = float(loss_weight)

    def forward(self, pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
        """Args:
            pred: (B, C, H, W) centerness logits.
            target: (B, C, H, W) centerness in [0, 1].
            weight: mask broadcastable to ``pred``, or None.
        """
        _check_shapes(pred, target, 'GaussianLSSCenternessLoss')
        loss = F.mse_loss(pred.float().sigmoid(), target.float(), reduction='none')
        return self.loss_weight * masked_mean(loss, weight)


@MODELS.register_module()
class GaussianLSSOffsetLoss(nn.Module):
    """L1 distance between predicted and target centre offsets, on the pixels of a mask.

    ``l = |o_pred - o_target|`` per pixel and component (BEV pixels), averaged over the pixels
    given by ``weight`` (the head passes the visibility mask, the official loss over every
    pixel with target 0 off the objects, or that mask restricted to ``seg > 0``); with an
    all-zero mask the loss is 0.

    Args:
        loss_weight: factor of the loss (0.1 in GaussianLSS).
    """

    def __init__(self, loss_weight: float = 0.1) -> None:
        super().__init__()
        self.loss_weight = float(loss_weight)

    def forward(self, pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
        """Args:
            pred: (B, 2, H, W) offsets in BEV pixels (channel 0 = x/column, 1 = y/row).
            target: (B, 2, H, W) target offsets.
            weight: (B, 1, H, W) pixel mask, or None for every pixel.
        """
        _check_shapes(pred, target, 'GaussianLSSOffsetLoss')
        loss = F.l1_loss(pred.float(), target.float(), reduction='none')
        return self.loss_weight * masked_mean(loss, weight)
