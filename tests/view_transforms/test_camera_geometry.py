"""geometry (camera chain, BEV pixels): pixel centres, the exact inverse of the camera chain,
BEV pixels."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from vt_helpers import (fit_width_aug, make_rig, random_aug, random_bev_aug)

from projects.GaussianLSS.gaussianlss import geometry as cg
from projects.GaussianLSS.gaussianlss.geometry import project_points_np as np_project

CAMS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
        'CAM_BACK_RIGHT')


def expected_point(pixel, depth, cam2img, lidar2cam, img_aug, lidar_aug):
    """Plain matrix algebra: undo the image aug, back-project with K, to LiDAR, BEV aug."""
    uv = np.linalg.solve(img_aug[:2, :2], np.asarray(pixel, float) - img_aug[:2, 3])
    xc = depth * np.linalg.solve(cam2img[:3, :3], np.array([uv[0], uv[1], 1.0]))
    x_orig = np.linalg.solve(lidar2cam, np.append(xc, 1.0))
    return (lidar_aug @ x_orig)[:3]


def test_feature_pixel_centres_follow_the_half_pixel_convention():
    pix = cg.feature_pixel_centers((3, 5), (8.0, 4.0))
    assert pix.shape == (3, 5, 2)
    assert torch.equal(pix[0, 0], torch.tensor([2.0, 4.0]))  # ((0 + .5) 4, (0 + .5) 8)
    assert torch.equal(pix[2, 4], torch.tensor([18.0, 20.0]))
    assert cg.resolve_feature_stride((28, 60), (224, 480)) == (8.0, 8.0)
    assert cg.resolve_feature_stride((28, 60), (224, 480), 16) == (16.0, 16.0)
    with pytest.raises(ValueError, match='image_size'):
        cg.resolve_feature_stride((28, 60))


@pytest.mark.parametrize('img_aug', ['none', 'fit', 'random'])
@pytest.mark.parametrize('bev_aug', [False, True])
def test_rays_invert_the_camera_chain(img_aug, bev_aug):
    n = 6
    k, l2c = make_rig(n, seed=3)
    aug = {'none': np.tile(np.eye(4), (n, 1, 1)), 'fit': fit_width_aug(n),
           'random': random_aug(n, 5)}[img_aug]
    laug = random_bev_aug(7) if bev_aug else np.eye(4)
    f_h, f_w, stride = 4, 6, (56.0, 80.0)
    t = lambda a: torch.as_tensor(a)[None]  # noqa: E731
    rays = cg.camera_rays((f_h, f_w), stride, t(k @ l2c), t(aug), t(laug), dtype=torch.float64)
    depths = torch.tensor([1.5, 7.25, 33.0])
    pts = rays.points(depths)[0].numpy()  # (N, D, fH, fW, 3)
    pix = cg.feature_pixel_centers((f_h, f_w), stride, dtype=torch.float64).numpy()
    for v in range(n):
        for di, d in enumerate(depths.tolist()):
            for i, j in ((0, 0), (3, 5), (1, 4)):
                want = expected_point(pix[i, j], d, k[v], l2c[v], aug[v], laug)
                np.testing.assert_allclose(pts[v, di, i, j], want, atol=1e-9)
        # and the data layer's projection sends them back onto the pixel at that depth
        uv, dep = np_project(pts[v].reshape(-1, 3), k[v] @ l2c[v], aug[v], laug)
        np.testing.assert_allclose(uv, np.broadcast_to(pix, (3, f_h, f_w, 2)).reshape(-1, 2),
                                   atol=1e-8)
        np.testing.assert_allclose(dep, np.repeat(depths.numpy(), f_h * f_w), atol=1e-9)


def test_torch_projection_matches_the_data_layer_and_inverts_unprojection():
    n = 6
    k, l2c = make_rig(n, seed=1)
    aug, laug = random_aug(n, 2), random_bev_aug(3)
    pts = np.random.default_rng(0).uniform([-40, -40, -2], [40, 40, 3], (50, 3))
    t = lambda a: torch.as_tensor(a)[None]  # noqa: E731
    uv, dep = cg.project_points(t(pts), t(k @ l2c), t(aug), t(laug))
    for v in range(n):
        uv_np, dep_np = np_project(pts, k[v] @ l2c[v], aug[v], laug)
        np.testing.assert_allclose(uv[0, v].numpy(), uv_np, rtol=1e-10, atol=1e-6)
        np.testing.assert_allclose(dep[0, v].numpy(), dep_np, atol=1e-9)
    back = cg.unproject_pixels(uv, dep, t(k @ l2c), t(aug), t(laug))[0]
    np.testing.assert_allclose(back.numpy(), np.broadcast_to(pts, (n, 50, 3)), atol=1e-7)


def test_intrinsics_and_camera2lidar_give_lidar2img():
    k, l2c = make_rig(3)
    got = cg.lidar2img_from_intrinsics(torch.as_tensor(k[None, :, :3, :3]),
                                       torch.as_tensor(np.linalg.inv(l2c))[None])
    np.testing.assert_allclose(got[0].numpy(), k @ l2c, atol=1e-9)


def test_bev_pixels_follow_the_grid_convention():
    xy = torch.tensor([[-50.0, -50.0], [-49.75, -49.75], [0.0, 10.0], [49.9, 49.9]])
    uv = cg.metric_to_bev_pixels(xy, (-50, -50, 50, 50), (200, 200))
    np.testing.assert_allclose(uv.numpy(), [[0, 0], [0.5, 0.5], [100, 120], [199.8, 199.8]],
                               atol=1e-4)
    # anisotropic grid: H rows along y, W columns along x
    uv = cg.metric_to_bev_pixels(torch.tensor([[0.0, 0.0]]), (-50, -25, 50, 25), (50, 100))
    np.testing.assert_allclose(uv.numpy(), [[50.0, 25.0]])


def test_bad_matrices_raise_naming_the_argument():
    k, l2c = make_rig(2)
    l2i = torch.as_tensor(k @ l2c)[None]
    aug = torch.as_tensor(fit_width_aug(2))[None]
    eye = torch.eye(4, dtype=torch.float64)[None]
    bad = aug.clone()
    bad[0, 0, 2, 2] = 2.0  # would change the depth
    with pytest.raises(ValueError, match='img_aug_matrix'):
        cg.ray_matrices(l2i, bad, eye)
    bad = aug.clone()
    bad[0, 1, 0, 2] = 0.5  # depth-dependent pixel shift
    with pytest.raises(ValueError, match='img_aug_matrix'):
        cg.ray_matrices(l2i, bad, eye)
    with pytest.raises(ValueError, match='lidar_aug_matrix'):
        cg.ray_matrices(l2i, aug, torch.zeros(1, 4, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match='lidar_aug_matrix'):
        cg.ray_matrices(l2i, aug, eye[:, None])
    with pytest.raises(ValueError, match='lidar2img'):
        cg.ray_matrices(torch.zeros_like(l2i), aug, eye)
    with pytest.raises(ValueError, match='lidar2img'):
        cg.ray_matrices(l2i[..., :3, :], aug, eye)


def test_real_keyframe_box_centres_from_their_pixel_and_depth(real_info):
    """Unprojecting each camera instance's centre_2d at its depth gives the box centre."""
    centres = np.array([inst['bbox_3d'][:3] for inst in real_info['instances']])
    laug = random_bev_aug(11)
    n_checked = 0
    for cam in CAMS:
        img = real_info['images'][cam]
        k = np.eye(4)
        k[:3, :3] = np.asarray(img['cam2img'])
        l2c = np.asarray(img['lidar2cam'])
        aug = fit_width_aug(1)[0]
        insts = real_info['cam_instances'].get(cam, [])
        if not insts:
            continue
        c2d = np.array([i['center_2d'] for i in insts])
        dep = np.array([i['depth'] for i in insts])
        pix = c2d @ aug[:2, :2].T + aug[:2, 3]  # where the centre is in the network input
        t = lambda a: torch.as_tensor(np.asarray(a, np.float64))[None, None]  # noqa: E731
        pts = cg.unproject_pixels(t(pix), t(dep), t(k @ l2c), t(aug),
                                  torch.as_tensor(laug)[None])[0, 0].numpy()
        orig = (pts - laug[:3, 3]) @ np.linalg.inv(laug[:3, :3]).T
        dist = np.linalg.norm(orig[:, None] - centres[None], axis=-1).min(1)
        assert dist.max() < 2e-3, (cam, dist.max())
        n_checked += len(insts)
    assert n_checked >= 20
