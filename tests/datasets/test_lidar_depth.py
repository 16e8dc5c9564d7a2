"""LiDAR depth supervision: the per-feature-pixel target, its packing, the loss and the model.

The target is checked by hand on a pinhole camera (which pixel a point lands in, the nearest
of several, points behind or outside dropped), then for invariance: a BEV augmentation applied
to the points and composed onto ``lidar_aug_matrix`` gives the same map, an image flip mirrors
it. On the tiny synthetic set the pipeline packs it and a short training on it makes the depth
means match the LiDAR.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from glss_data_helpers import front_camera
from projects.GaussianLSS.gaussianlss.geometry import (affine3_to_aug4, bev_aug_matrix,
                                                       image_aug_affine, lidar_depth_map)
from projects.GaussianLSS.gaussianlss.losses import GaussianLSSDepthLoss

W, H, STRIDE = 64, 32, 8  # a 64x32 input: an 8x4 feature grid


def _camera():
    k, lidar2cam = front_camera(width=W, height=H)
    k = k.copy()
    k[0, 0] = k[1, 1] = 40.0
    cam2img = np.eye(4)
    cam2img[:3, :3] = k
    return (cam2img @ lidar2cam)[None], np.eye(4)[None]


def _point_at(pixel, depth, l2i):
    """The LiDAR point that projects to continuous pixel ``pixel`` at camera depth ``depth``."""
    p = np.array([pixel[0] * depth, pixel[1] * depth, depth, 1.0])
    return (np.linalg.inv(l2i[0]) @ p)[:3]


def test_depth_map_by_hand():
    l2i, aug = _camera()
    pts = np.stack([
        _point_at((3.0, 2.0), 7.0, l2i),     # feature pixel (0, 0)
        _point_at((5.0, 6.0), 4.0, l2i),     # the same pixel, nearer: kept
        _point_at((60.0, 30.0), 20.0, l2i),  # (3, 7)
        _point_at((20.0, 20.0), -5.0, l2i),  # behind the camera: dropped
        _point_at((70.0, 10.0), 9.0, l2i),   # right of the image: dropped
    ])
    depth = lidar_depth_map(pts, l2i, aug, None, (H // STRIDE, W // STRIDE), (STRIDE, STRIDE))
    assert depth.shape == (1, 4, 8) and depth.dtype == np.float32
    expected = np.zeros((1, 4, 8), np.float32)
    expected[0, 0, 0], expected[0, 3, 7] = 4.0, 20.0
    np.testing.assert_allclose(depth, expected, atol=1e-4)


def _random_scene_points(rng, l2i, n=400):
    pix = rng.uniform((0, 0), (W, H), (n, 2))
    return np.stack([_point_at(p, d, l2i) for p, d in zip(pix, rng.uniform(2, 40, n))])


def test_depth_map_follows_the_bev_and_image_augmentations():
    rng = np.random.default_rng(0)
    l2i, aug = _camera()
    pts = _random_scene_points(rng, l2i)
    size, stride = (H // STRIDE, W // STRIDE), (STRIDE, STRIDE)
    plain = lidar_depth_map(pts, l2i, aug, None, size, stride)
    assert (plain > 0).mean() > 0.9

    m = bev_aug_matrix(rotation=0.4, scale=1.05, translation=(0.5, -1.0, 0.2), flip_x=True)
    moved = pts @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose(lidar_depth_map(moved, l2i, aug, m, size, stride), plain,
                               atol=1e-4)
    # forgetting the BEV augmentation moves the points to other pixels
    assert not np.allclose(lidar_depth_map(moved, l2i, aug, None, size, stride), plain,
                           atol=1e-2)

    flip = affine3_to_aug4(image_aug_affine((1.0, 1.0), (0.0, 0.0), True, 0.0, (H, W)))[None]
    np.testing.assert_allclose(lidar_depth_map(pts, l2i, flip, None, size, stride),
                               plain[:, :, ::-1], atol=1e-4)


def test_depth_map_bad_input():
    l2i, aug = _camera()
    with pytest.raises(ValueError, match='lidar2img and img_aug_matrix'):
        lidar_depth_map(np.zeros((3, 3)), l2i[0], aug[0], None, (4, 8), (8, 8))
    with pytest.raises(ValueError, match=r'points must be \(P, 3\+\)'):
        lidar_depth_map(np.zeros((3, 2)), l2i, aug, None, (4, 8), (8, 8))


def test_transform_needs_points_and_a_divisible_input():
    from projects.GaussianLSS.gaussianlss.datasets.transforms import GaussianLSSLidarDepth

    l2i, aug = _camera()
    t = GaussianLSSLidarDepth(feature_stride=8)
    base = dict(lidar2img=l2i, img_aug_matrix=aug, img_shape=(H, W))
    with pytest.raises(KeyError, match='LoadPointsFromFile'):
        t(dict(base))
    with pytest.raises(ValueError, match='not a multiple of feature_stride 8'):
        t(dict(base, points=np.zeros((1, 3)), img_shape=(30, 64)))
    pts = _random_scene_points(np.random.default_rng(1), l2i)
    out = t(dict(base, points=pts))
    assert out['gt_depth'].shape == (1, 4, 8) and 'points' not in out
    # points the BEV augmentation moved, with its matrix: the same target
    m = bev_aug_matrix(rotation=-0.3, flip_y=True)
    moved = t(dict(base, points=pts @ m[:3, :3].T, lidar_aug_matrix=m))
    np.testing.assert_allclose(moved['gt_depth'], out['gt_depth'], atol=1e-4)


def test_depth_loss_by_hand():
    bins = torch.tensor([2.0, 4.0, 6.0])
    logits = torch.randn(1, 2, 3, 1, 2, requires_grad=True)
    target = torch.tensor([[[[2.2, 0.0]], [[5.2, 9.0]]]])  # bin 0, none, bin 2, outside
    loss = GaussianLSSDepthLoss(loss_weight=2.0)(logits, target, bins, (1.0, 7.0))
    lp = logits.detach().log_softmax(2)
    expected = -2.0 * (lp[0, 0, 0, 0, 0] + lp[0, 1, 2, 0, 0]) / 2
    torch.testing.assert_close(loss, expected)
    loss.backward()
    assert logits.grad[0, 0, :, 0, 1].abs().sum() == 0  # no LiDAR: no gradient
    assert logits.grad[0, 1, :, 0, 1].abs().sum() == 0  # beyond the range: none either

    empty = GaussianLSSDepthLoss()(logits, torch.zeros(1, 2, 1, 2), bins, (1.0, 7.0))
    assert empty.item() == 0 and empty.requires_grad
    with pytest.raises(ValueError, match=r'gt_depth must be \(B, N, fH, fW\)'):
        GaussianLSSDepthLoss()(logits, torch.zeros(1, 2, 2, 1), bins, (1.0, 7.0))


def _depth_cfg(root, view_transform='GaussianLSSTransform'):
    """The BEVDet quickstart (it has LiDAR depth supervision), on the tiny set."""
    from mmengine.config import Config

    cfg = Config.fromfile(str(Path(__file__).resolve().parents[2] / 'configs' / 'quickstart' /
                              'bevdet_quickstart_cpu.py'))
    for split in ('train', 'val', 'test'):
        cfg[f'{split}_dataloader'].dataset.data_root = str(root) + '/'
    cfg.model.view_transform.type = view_transform
    return cfg


@pytest.mark.parametrize('view_transform', ['GaussianLSSTransform', 'LSSBaselineTransform'])
def test_depth_supervision_trains_the_depth_distributions(tiny_nuscenes_root, view_transform):
    """The packed target has LiDAR where the views see the ground and objects; a short
    training on one frame moves the depth means onto it, and the samples without target are
    rejected by name."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.dataset import pseudo_collate
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')
    torch.manual_seed(0)
    cfg = _depth_cfg(tiny_nuscenes_root, view_transform)
    ds = DATASETS.build(cfg.train_dataloader.dataset)
    sample = ds[0]
    gt = sample['data_samples'].gt_depth
    n, _, h, w = sample['inputs']['img'].shape
    assert gt.shape == (n, h // 8, w // 8)
    assert 0.3 < (gt > 0).float().mean() < 1.0  # the sky rows have none

    model = MODELS.build(cfg.model)
    model.init_weights()
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=5e-3)
    batch = model.data_preprocessor(pseudo_collate([sample]), training=True)
    # the aux the view transformer returns in each loss call (its depth means)
    latest = {}
    model.view_transform.register_forward_hook(
        lambda m, args, out: latest.__setitem__('aux', out.aux))

    def abs_rel():
        aux = latest['aux']
        valid = (gt > 1.0) & (gt < 61.0)
        return float(((aux.depth_mean[0] - gt).abs() / gt.clamp(min=1e-3))[valid].mean())

    first = None
    for step in range(60):
        losses = model(**batch, mode='loss')
        if first is None:
            first, rel0 = float(losses['loss_depth']), abs_rel()
        opt.zero_grad()
        losses['loss_depth'].backward()
        opt.step()
    model(**batch, mode='loss')
    assert abs_rel() < 0.5 * rel0 and abs_rel() < 0.2, (rel0, abs_rel())

    del sample['data_samples'].gt_depth
    batch = model.data_preprocessor(pseudo_collate([sample]), training=True)
    with pytest.raises(KeyError, match='has no gt_depth'):
        model(**batch, mode='loss')
