"""The 10-number 3D box code of DETR3D/BEVFormer-style query heads and its NMS-free decoder.

A 9-dim box in mmdet3d's LiDAR layout (the ``tensor`` of :class:`LiDARInstance3DBoxes` with
velocity) is ``(x, y, z, dx, dy, dz, yaw, vx, vy)``: ``(x, y)`` the BEV centre and ``z`` the
bottom of the box in metres, ``(dx, dy, dz)`` the sizes along the box's own x, y, z axes in
metres, ``yaw`` the heading in radians and ``(vx, vy)`` the velocity in m/s. Its code is::

    code = (x, y, z + dz / 2, log dx, log dy, log dz, sin yaw, cos yaw, vx, vy)

i.e. (cx, cy, log w, log l, cz, log h, sin, cos, vx, vy) in the DETR3D naming with w = dx,
l = dy, h = dz, in this order: ``code[0:2]`` = (cx, cy), ``code[2:4]`` = (log dx, log dy),
``code[4]`` = cz, the gravity centre, ``code[5]`` = log dz. The logarithm makes the size
residual scale-free, (sin, cos) has no 2 pi wrap-around for the L1 loss, and the gravity
centre is where a query's reference point sits. The inverse is::

    z = cz - exp(code[5]) / 2,  (dx, dy, dz) = exp(code[2, 3, 5]),  yaw = atan2(sin, cos)

which returns every box it was given (yaw modulo 2 pi); a code whose (sin, cos) is not on the
unit circle decodes to the yaw of its direction.
"""
from __future__ import annotations

from typing import Sequence

import torch
from mmdet3d.registry import TASK_UTILS
from torch import Tensor

__all__ = ['encode_box_code', 'decode_box_code', 'GaussianLSSNMSFreeCoder', 'CODE_SIZE']

CODE_SIZE = 10


def encode_box_code(boxes: Tensor) -> Tensor:
    """Encode 9-dim LiDAR boxes into the 10-number code (see the module docstring).

    Args:
        boxes: (N, 9) ``(x, y, z, dx, dy, dz, yaw, vx, vy)``, metres / radians / m/s, ``z``
            the bottom of the box (the layout of ``LiDARInstance3DBoxes.tensor``); sizes > 0.

    Returns:
        (N, 10) ``(cx, cy, log dx, log dy, cz, log dz, sin yaw, cos yaw, vx, vy)``.
    """
    if boxes.dim() != 2 or boxes.shape[1] != 9:
        raise ValueError('encode_box_code: boxes must be (N, 9) (x, y, z, dx, dy, dz, yaw, vx, '
                         f'vy) LiDAR boxes with velocity, got {tuple(boxes.shape)}')
    x, y, z, dx, dy, dz, yaw, vx, vy = boxes.unbind(-1)
    cz = z + 0.5 * dz
    return torch.stack([x, y, dx.log(), dy.log(), cz, dz.log(), yaw.sin(), yaw.cos(), vx, vy],
                       dim=-1)


def decode_box_code(codes: Tensor) -> Tensor:
    """Decode the 10-number code back into 9-dim LiDAR boxes (bottom-centre ``z``).

    Args:
        codes: (..., 10) ``(cx, cy, log dx, log dy, cz, log dz, sin yaw, cos yaw, vx, vy)``.

    Returns:
        (..., 9) ``(x, y, z, dx, dy, dz, yaw, vx, vy)`` with ``z = cz - dz / 2`` and
        ``yaw = atan2(sin, cos)`` in (-pi, pi].
    """
    if codes.shape[-1] != CODE_SIZE:
        raise ValueError(f'decode_box_code: codes must be (..., {CODE_SIZE}), got '
                         f'{tuple(codes.shape)}')
    cx, cy, ldx, ldy, cz, ldz, sin, cos, vx, vy = codes.unbind(-1)
    dx, dy, dz = ldx.exp(), ldy.exp(), ldz.exp()
    yaw = torch.atan2(sin, cos)
    return torch.stack([cx, cy, cz - 0.5 * dz, dx, dy, dz, yaw, vx, vy], dim=-1)


@TASK_UTILS.register_module()
class GaussianLSSNMSFreeCoder:
    """NMS-free decoder of a set-prediction head: top-k over queries x classes, no NMS.

    A DETR-style head predicts each object once (one-to-one Hungarian training), so boxes are
    decoded by keeping the ``max_num`` largest sigmoid scores over all (query, class) pairs,
    then dropping those under ``score_threshold`` and those whose gravity centre
    ``(cx, cy, cz)`` lies outside ``post_center_range``. A query may appear with several
    classes (as in DETR3D/BEVFormer).

    Args:
        post_center_range: (x_min, y_min, z_min, x_max, y_max, z_max) metres, the region a
            kept box's gravity centre must lie in (inclusive), or None for no filter.
        max_num: k of the top-k (300 in BEVFormer).
        score_threshold: keep scores strictly above this (0.05), or None for no threshold.
        num_classes: C, the number of classes of the scores.
    """

    def __init__(self, post_center_range: Sequence[float] | None = (-61.2, -61.2, -10.0, 61.2,
                                                                    61.2, 10.0),
                 max_num: int = 300, score_threshold: float | None = 0.05,
                 num_classes: int = 10) -> None:
        if post_center_range is not None:
            post_center_range = [float(v) for v in post_center_range]
            if len(post_center_range) != 6 or any(
                    post_center_range[i] >= post_center_range[i + 3] for i in range(3)):
                raise ValueError('GaussianLSSNMSFreeCoder: post_center_range must be (x_min, '
                                 'y_min, z_min, x_max, y_max, z_max) with min < max, got '
                                 f'{post_center_range}')
        if int(max_num) < 1:
            raise ValueError(f'GaussianLSSNMSFreeCoder: max_num must be >= 1, got {max_num}')
        if int(num_classes) < 1:
            raise ValueError(f'GaussianLSSNMSFreeCoder: num_classes must be >= 1, got '
                             f'{num_classes}')
        self.post_center_range = post_center_range
        self.max_num = int(max_num)
        self.score_threshold = score_threshold
        self.num_classes = int(num_classes)
        self.code_size = CODE_SIZE

    def encode(self, boxes: Tensor) -> Tensor:
        """(N, 9) LiDAR boxes -> (N, 10) codes (:func:`encode_box_code`)."""
        return encode_box_code(boxes)

    def decode_single(self, cls_scores: Tensor, bbox_preds: Tensor) -> dict[str, Tensor]:
        """Decode one sample.

        Args:
            cls_scores: (Q, C) classification logits.
            bbox_preds: (Q, 10) box codes, centres in metres.

        Returns:
            dict with ``bboxes`` (K, 9) LiDAR boxes (bottom-centre ``z``), ``scores`` (K,)
            sigmoid scores in decreasing order and ``labels`` (K,) int64 class indices,
            K <= ``max_num``.
        """
        if cls_scores.dim() != 2 or cls_scores.shape[1] != self.num_classes:
            raise ValueError(f'GaussianLSSNMSFreeCoder: cls_scores must be (Q, '
                             f'{self.num_classes}), got {tuple(cls_scores.shape)}')
        if bbox_preds.shape != (cls_scores.shape[0], CODE_SIZE):
            raise ValueError(f'GaussianLSSNMSFreeCoder: bbox_preds must be ({cls_scores.shape[0]}, '
                             f'{CODE_SIZE}), got {tuple(bbox_preds.shape)}')
        scores_all = cls_scores.sigmoid().flatten()
        k = min(self.max_num, scores_all.numel())
        scores, index = scores_all.topk(k)
        labels = index % self.num_classes
        codes = bbox_preds[torch.div(index, self.num_classes, rounding_mode='floor')]
        keep = torch.ones_like(scores, dtype=torch.bool)
        if self.score_threshold is not None:
            keep &= scores > self.score_threshold
        if self.post_center_range is not None:
            rng = codes.new_tensor(self.post_center_range)
            centre = codes[:, [0, 1, 4]]
            keep &= ((centre >= rng[:3]) & (centre <= rng[3:])).all(dim=1)
        return dict(bboxes=decode_box_code(codes[keep]), scores=scores[keep],
                    labels=labels[keep])

    def decode(self, cls_scores: Tensor, bbox_preds: Tensor) -> list[dict[str, Tensor]]:
        """Decode a batch: (B, Q, C) logits and (B, Q, 10) codes -> B dicts of
        :meth:`decode_single`."""
        if cls_scores.dim() != 3 or bbox_preds.dim() != 3:
            raise ValueError('GaussianLSSNMSFreeCoder.decode: cls_scores (B, Q, C) and '
                             f'bbox_preds (B, Q, 10) expected, got {tuple(cls_scores.shape)} and '
                             f'{tuple(bbox_preds.shape)}')
        return [self.decode_single(c, b) for c, b in zip(cls_scores, bbox_preds)]
