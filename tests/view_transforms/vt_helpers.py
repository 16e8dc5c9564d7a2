"""Helpers of the view-transformer tests: a synthetic nuScenes-like camera rig, metas, the
cameras of the metas, and the fused renders of ``splat``/``pool``."""
from __future__ import annotations

import math

import numpy as np
import torch

from projects.GaussianLSS.gaussianlss.geometry import (affine3_to_aug4, bev_aug_matrix,
                                                       image_aug_affine)
from projects.GaussianLSS.gaussianlss.structures import CameraInputs

ORIG_SIZE = (900, 1600)  # (H, W) of the raw images
NET_SIZE = (224, 480)  # (H, W) of the network input


def make_rig(num_views: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole cameras around the car, 1.6 m up, yaws spread over the circle.

    Returns:
        ``cam2img`` (N, 4, 4) and ``lidar2cam`` (N, 4, 4), float64, for 1600x900 images.
    """
    rng = np.random.default_rng(seed)
    cam2img, lidar2cam = [], []
    for k in range(num_views):
        yaw = math.pi / 2 + 2 * math.pi * k / num_views + rng.uniform(-0.1, 0.1)
        pitch = rng.uniform(-0.05, 0.05)
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                        math.sin(pitch)])
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        rot = np.stack([right, down, fwd])  # rows: camera axes in LiDAR coordinates
        centre = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 1.6])
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = -rot @ centre
        k_mat = np.eye(4)
        f = 1260.0 + rng.uniform(-20, 20)
        k_mat[:3, :3] = [[f, 0.0, 800.0 + rng.uniform(-10, 10)],
                         [0.0, f * (1 + rng.uniform(-0.01, 0.01)), 450.0 + rng.uniform(-10, 10)],
                         [0.0, 0.0, 1.0]]
        cam2img.append(k_mat)
        lidar2cam.append(m)
    return np.stack(cam2img), np.stack(lidar2cam)


def fit_width_aug(num_views: int) -> np.ndarray:
    """GaussianLSS' test-time resize of 1600x900 to 480 wide, top rows cropped to 224."""
    s = NET_SIZE[1] / ORIG_SIZE[1]
    new_h = round(ORIG_SIZE[0] * s)
    a = image_aug_affine((s, s), (0, new_h - NET_SIZE[0]), False, 0.0, NET_SIZE)
    return np.tile(affine3_to_aug4(a), (num_views, 1, 1))


def random_aug(num_views: int, seed: int) -> np.ndarray:
    """Resize/crop/flip/rotate per view, different for each view."""
    rng = np.random.default_rng(seed)
    mats = []
    for _ in range(num_views):
        s = rng.uniform(0.31, 0.4)
        crop = (rng.uniform(0, 1600 * s - NET_SIZE[1]), rng.uniform(0, 900 * s - NET_SIZE[0]))
        a = image_aug_affine((s, s * rng.uniform(0.97, 1.03)), crop, bool(rng.random() < 0.5),
                             rng.uniform(-8, 8), NET_SIZE)
        mats.append(affine3_to_aug4(a))
    return np.stack(mats)


def random_bev_aug(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return bev_aug_matrix(rotation=rng.uniform(-0.6, 0.6), scale=rng.uniform(0.9, 1.1),
                          translation=(rng.normal(0, 0.5), rng.normal(0, 0.5), 0.0),
                          flip_x=bool(rng.random() < 0.5), flip_y=bool(rng.random() < 0.5))


def make_metas(batch: int, num_views: int = 6, img_aug: str = 'fit',
               bev_aug: bool = False, seed: int = 0) -> list[dict]:
    """Per-sample metainfo as PackGaussianLSSInputs packs it (numpy float64)."""
    metas = []
    for b in range(batch):
        k, l2c = make_rig(num_views, seed + b)
        aug = fit_width_aug(num_views) if img_aug == 'fit' else random_aug(num_views, seed + b)
        metas.append(dict(
            cam2img=k, lidar2cam=l2c, lidar2img=k @ l2c, cam2lidar=np.linalg.inv(l2c),
            img_aug_matrix=aug,
            lidar_aug_matrix=random_bev_aug(seed + b) if bev_aug else np.eye(4),
            img_shape=NET_SIZE, pad_shape=NET_SIZE))
    return metas


def stack_meta(metas: list[dict], key: str, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``key`` of every sample as one (B, ...) tensor (float32, as a collated batch)."""
    return torch.as_tensor(np.stack([m[key] for m in metas]), dtype=dtype)


def cams(metas: list[dict], device: str = 'cpu') -> CameraInputs:
    """The :class:`CameraInputs` of metas (what the models build from the data samples)."""
    return CameraInputs.from_metainfo(metas, len(metas[0]['lidar2img']), device)


def fused(m, maps_and_aux) -> tuple[torch.Tensor, object]:
    """``splat``'s / ``pool``'s per-scale maps fused by ``m`` (the map on the finest grid, as
    the forward fuses them before ``bev_convs``) and the aux."""
    maps, aux = maps_and_aux
    return m.fusion(maps), aux
