r"""Depth along the camera rays: the LiDAR depth target of the feature pixels (numpy) and the
moments of a categorical depth distribution (torch, with its numpy twin for the analysis code).

A view transformer predicts per feature pixel a distribution ``p`` over the depth bin centres
``d_1..d_D``; its moments are

.. math::
    \bar d = \sum_i p_i d_i, \qquad \sigma_d^2 = \sum_i p_i (d_i - \bar d)^2 ,

in the centred form (no cancellation for peaked distributions far away, as
``E[d^2] - E[d]^2`` would have). :func:`depth_moments` is what every torch caller uses (the
GaussianLSS Gaussians and embeddings, the LSS baseline's mean, the pictures);
:func:`depth_moments_np` computes the same formula on numpy arrays in float64 for the
depth-uncertainty analysis.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from torch import Tensor

from .camera import project_points_np

__all__ = ['lidar_depth_map', 'depth_moments', 'depth_moments_np']


def lidar_depth_map(points: np.ndarray, lidar2img: np.ndarray, img_aug_matrix: np.ndarray,
                    lidar_aug_matrix: np.ndarray | None, feature_size: Sequence[int],
                    stride: Sequence[float], min_depth: float = 1e-3) -> np.ndarray:
    """Nearest LiDAR depth per feature pixel of every view (BEVDepth's depth target).

    Each point is projected onto every augmented image (:func:`.camera.project_points_np`); a
    point in front of a camera and inside its ``(fH s_y, fW s_x)`` input falls into feature pixel
    ``(floor(v / s_y), floor(u / s_x))``, which keeps the smallest depth of its points (the
    surface the pixel sees, not what lies behind it).

    Args:
        points: (P, 3+) metres in the *augmented* LiDAR frame (columns beyond 3 ignored).
        lidar2img: (N, 4, 4) ``cam2img @ lidar2cam``. img_aug_matrix: (N, 4, 4).
        lidar_aug_matrix: (4, 4) BEV augmentation the points went through, or None.
        feature_size: ``(fH, fW)``. stride: ``(s_y, s_x)`` image pixels per feature pixel.
        min_depth: smallest camera depth kept, metres.

    Returns:
        (N, fH, fW) float32 metres, 0 where no point falls.
    """
    l2i = np.asarray(lidar2img, np.float64)
    aug = np.asarray(img_aug_matrix, np.float64)
    if l2i.ndim != 3 or l2i.shape[1:] != (4, 4) or aug.shape != l2i.shape:
        raise ValueError(f'lidar2img and img_aug_matrix must be (N, 4, 4), got {l2i.shape} and '
                         f'{aug.shape}')
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f'points must be (P, 3+), got {pts.shape}')
    f_h, f_w = int(feature_size[0]), int(feature_size[1])
    s_y, s_x = float(stride[0]), float(stride[1])
    uv, depth = project_points_np(pts[:, :3], l2i, aug, lidar_aug_matrix)  # (N, P, 2), (N, P)
    keep = (depth > min_depth) & (uv[..., 0] >= 0) & (uv[..., 0] < f_w * s_x) & \
        (uv[..., 1] >= 0) & (uv[..., 1] < f_h * s_y)
    view, idx = np.nonzero(keep)
    col = (uv[view, idx, 0] / s_x).astype(np.int64)
    row = (uv[view, idx, 1] / s_y).astype(np.int64)
    out = np.full(len(l2i) * f_h * f_w, np.inf)
    np.minimum.at(out, (view * f_h + row) * f_w + col, depth[view, idx])
    out[np.isinf(out)] = 0.0
    return out.reshape(len(l2i), f_h, f_w).astype(np.float32)


def depth_moments(depth_probs: Tensor, depth_bins: Tensor) -> tuple[Tensor, Tensor]:
    r"""Mean and variance of per-pixel depth distributions (torch).

    ``\bar d = \sum_i p_i d_i``, ``\sigma_d^2 = \sum_i p_i (d_i - \bar d)^2`` (the centred form:
    no cancellation for peaked distributions far away), in the dtype of ``depth_probs``.

    Args:
        depth_probs (Tensor[B, N, D, fH, fW]): probabilities over the bins (dim 2 sums to 1).
        depth_bins (Tensor[D]): bin centres, metres.

    Returns:
        ``mean`` and ``var`` (Tensor[B, N, fH, fW]), metres and metres².
    """
    if depth_probs.dim() != 5 or depth_probs.shape[2] != depth_bins.numel():
        raise ValueError(f'depth_probs must be (B, N, D={depth_bins.numel()}, fH, fW), got '
                         f'{tuple(depth_probs.shape)}')
    d = depth_bins.to(depth_probs).view(1, 1, -1, 1, 1)
    mean = (depth_probs * d).sum(2)
    var = (depth_probs * (d - mean.unsqueeze(2)).square()).sum(2)
    return mean, var


def depth_moments_np(probs: np.ndarray, bin_centers: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    r"""The moments of :func:`depth_moments` for (K, D) distributions in numpy (float64).

    ``\bar d = \sum_i p_i d_i`` and ``\sigma_d^2 = \sum_i p_i (d_i - \bar d)^2`` (centred form)
    of K distributions over the (D,) bin centres; the pixels of the analysis code are rows.

    Returns:
        ``mean`` and ``var`` (K,), metres and metres², float64.
    """
    p = np.asarray(probs, np.float64)
    d = np.asarray(bin_centers, np.float64)
    mean = p @ d
    var = (p * (d[None] - mean[:, None]) ** 2).sum(1)
    return mean, var
