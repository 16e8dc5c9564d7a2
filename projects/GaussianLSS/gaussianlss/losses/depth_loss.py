r"""Depth supervision of the view transformers' depth distributions by LiDAR (BEVDepth).

Each feature pixel with a LiDAR depth ``t`` inside the depth range is a classification
example: its target is the bin whose centre is nearest to ``t``, the loss the cross-entropy
of the pixel's depth logits, averaged over those pixels::

    L = w * mean_{pixels with d_min <= t <= d_max}  -log softmax(logits)_{argmin_i |c_i - t|}
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn

__all__ = ['GaussianLSSDepthLoss']


@MODELS.register_module()
class GaussianLSSDepthLoss(nn.Module):
    """Cross-entropy of depth logits against the LiDAR depth's nearest bin.

    Args:
        loss_weight: ``w``.
    """

    def __init__(self, loss_weight: float = 1.0) -> None:
        super().__init__()
        self.loss_weight = float(loss_weight)

    def forward(self, depth_logits: Tensor, target: Tensor, depth_bins: Tensor,
                depth_range: Sequence[float]) -> Tensor:
        """
        Args:
            depth_logits (Tensor[B, N, D, fH, fW]): the view transformer's depth logits.
            target (Tensor[B, N, fH, fW]): LiDAR depth, metres (0: no point).
            depth_bins (Tensor[D]): bin centres, metres.
            depth_range: ``(d_min, d_max)``; pixels whose depth is outside are ignored.

        Returns:
            the weighted mean cross-entropy (0 with a gradient path when no pixel is valid).
        """
        b, n, d = depth_logits.shape[:3]
        if depth_bins.numel() != d:
            raise ValueError(f'depth_logits has {d} bins, depth_bins {depth_bins.numel()}')
        if target.shape != (b, n, *depth_logits.shape[3:]):
            raise ValueError(f'gt_depth must be (B, N, fH, fW) = '
                             f'{(b, n, *depth_logits.shape[3:])} like the depth logits, got '
                             f'{tuple(target.shape)}')
        t = target.to(depth_logits.device, torch.float32).flatten()
        valid = (t >= float(depth_range[0])) & (t <= float(depth_range[1]))
        logits = depth_logits.float().movedim(2, -1).reshape(-1, d)[valid]
        if logits.numel() == 0:
            return depth_logits.sum() * 0.0
        bins = depth_bins.to(t)
        label = (t[valid, None] - bins[None]).abs().argmin(1)
        return self.loss_weight * F.cross_entropy(logits, label)
