"""LSSBaselineTransform: depth x context, sum pooling into the shared BEV grid."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from test_camera_geometry import expected_point
from test_gaussian_lss import bins, one_gaussian_inputs, small_rays
from vt_helpers import NET_SIZE, cams, fused, make_metas, stack_meta

from projects.GaussianLSS.gaussianlss import geometry as cg
from projects.GaussianLSS.gaussianlss.structures import CameraInputs
from projects.GaussianLSS.gaussianlss.view_transforms import (GaussianLSSTransform,
                                                              LSSBaselineTransform)

SMALL = dict(mid_channels=16, num_res_blocks=1, image_size=NET_SIZE)


@pytest.mark.parametrize('img_aug,bev_aug', [('fit', False), ('random', True)])
def test_one_hot_depth_feature_lands_in_the_cell_of_its_point(img_aug, bev_aug):
    f_h, f_w, n = 14, 30, 6  # stride 16: fewer lifted points than 28 x 60, same geometry
    metas = make_metas(1, n, img_aug=img_aug, bev_aug=bev_aug, seed=6)
    stride = (NET_SIZE[0] / f_h, NET_SIZE[1] / f_w)
    rays = cg.camera_rays((f_h, f_w), stride, stack_meta(metas, 'lidar2img', torch.float64),
                          stack_meta(metas, 'img_aug_matrix', torch.float64),
                          stack_meta(metas, 'lidar_aug_matrix', torch.float64),
                          dtype=torch.float64)
    lss = LSSBaselineTransform(4, 3, bev_scales=(200, ), z_range=None, **SMALL).double()
    gauss = GaussianLSSTransform(4, 3, bev_scales=(200, ), **SMALL).double()
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 8:
        view, i, j, k = rng.integers(n), rng.integers(f_h), rng.integers(f_w), rng.integers(64)
        meta = metas[0]
        x = expected_point(((j + 0.5) * stride[1], (i + 0.5) * stride[0]), bins()[k].item(),
                           meta['cam2img'][view], meta['lidar2cam'][view],
                           meta['img_aug_matrix'][view], meta['lidar_aug_matrix'])
        u, v = (x[0] + 50) * 2, (x[1] + 50) * 2
        if not (0 <= u < 200 and 0 <= v < 200) or \
                np.abs(np.array([u % 1, v % 1]) - 0.5).max() > 0.45:
            continue
        feats, probs, _ = one_gaussian_inputs(rays, f_h, f_w, (view, i, j), k)
        out, _ = fused(lss, lss.pool(probs, feats, rays))
        nz = out[0].abs().sum(0).nonzero().tolist()
        assert nz == [[int(v), int(u)]], (nz, (u, v))
        torch.testing.assert_close(out[0, :, int(v), int(u)],
                                   torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
        # the same cell as GaussianLSS's peak for that pixel and depth
        g, _ = fused(gauss, gauss.splat(*one_gaussian_inputs(rays, f_h, f_w, (view, i, j), k),
                                        rays))
        assert np.unravel_index(g[0, 0].argmax().item(), (200, 200)) == (int(v), int(u))
        checked += 1


def test_sum_pooling_adds_points_and_drops_those_outside():
    rays, _ = small_rays(n=1, f_h=2, f_w=2, img_aug='fit', bev_aug=False)
    lss = LSSBaselineTransform(4, 1, bev_range=(-10, -10, 10, 10), bev_scales=(4, ),
                               z_range=None, **SMALL).double()
    ctx = torch.ones(1, 1, 1, 2, 2, dtype=torch.float64)
    probs = torch.full((1, 1, 64, 2, 2), 1 / 64, dtype=torch.float64)
    out, aux = fused(lss, lss.pool(probs, ctx, rays))
    pts = rays.points(lss.depth_bins.double())
    inside = ((pts[..., 0].abs() < 10) & (pts[..., 1].abs() < 10)).sum().item()
    # total mass = (number of points inside) / 64, each of the 4 pixels has mass 1 in all
    torch.testing.assert_close(out.sum(), torch.tensor(inside / 64, dtype=torch.float64))
    assert 0 < inside < 4 * 64
    assert aux.num_points == 4 * 64
    assert aux.num_points_kept == inside
    # a height slab below every point drops them all
    low = LSSBaselineTransform(4, 1, bev_range=(-10, -10, 10, 10), bev_scales=(4, ),
                               z_range=(-100.0, -99.0), **SMALL).double()
    assert not fused(low, low.pool(probs, ctx, rays))[0].any()


def test_shapes_gradients_and_call_forms():
    metas = make_metas(2, 3, img_aug='random', bev_aug=True, seed=3)
    m = LSSBaselineTransform(8, 5, bev_scales=(20, 40), **SMALL)
    x = torch.randn(2, 3, 8, 4, 8, requires_grad=True)
    out, aux = m(x, cams(metas))
    assert out.shape == (2, 5, 40, 40)
    assert aux.depth.shape == (2, 3, 64, 4, 8)
    assert aux.depth_mean.shape == (2, 3, 4, 8)
    (out * torch.randn_like(out)).sum().backward()
    assert m.depthnet[0].conv.weight.grad.abs().sum() > 0
    assert m.depthnet[-1].weight.grad[:64].abs().sum() > 0  # depth logits
    assert m.depthnet[-1].weight.grad[64:].abs().sum() > 0  # context
    assert x.grad.abs().sum() > 0
    m.eval()
    with torch.no_grad():
        ref = m(x, cams(metas)).bev
        l2i, aug = stack_meta(metas, 'lidar2img'), stack_meta(metas, 'img_aug_matrix')
        laug = stack_meta(metas, 'lidar_aug_matrix')
        k, c2l = stack_meta(metas, 'cam2img'), stack_meta(metas, 'cam2lidar')
        # points exactly on a cell border may flip cells between float32 and float64
        # matrices, so compare the total and most cells
        got = m(x, None, l2i, k, c2l, aug, laug, metas)  # BEVFusion's call: the BEV alone
        torch.testing.assert_close(got.sum(), ref.sum(), rtol=1e-3, atol=1e-3)
        assert ((got - ref).abs() > 1e-4).float().mean() < 0.01
        cameras = CameraInputs.from_metainfo(metas, x.shape[1], 'cpu')
        torch.testing.assert_close(m(x, cameras).bev, ref)
        # float64 matrices through the adapter: the cameras' BEV, bit for bit
        f64 = [stack_meta(metas, key, torch.float64)
               for key in ('lidar2img', 'img_aug_matrix', 'lidar_aug_matrix')]
        assert torch.equal(m.forward_bevfusion(x, None, f64[0], None, None, f64[1], f64[2]),
                           ref)


def test_single_conv_branch_is_bevfusions_depthnet():
    m = LSSBaselineTransform(8, 5, image_size=NET_SIZE, mid_channels=None, num_res_blocks=0)
    assert isinstance(m.depthnet, torch.nn.Conv2d) and m.depthnet.out_channels == 64 + 5
    from mmdet3d.registry import MODELS
    built = MODELS.build(dict(type='LSSBaselineTransform', in_channels=8, out_channels=5,
                              image_size=NET_SIZE, bev_scales=(50, ), mid_channels=None,
                              num_res_blocks=0))
    assert built(torch.randn(1, 2, 8, 4, 8), cams(make_metas(1, 2))).bev.shape == \
        (1, 5, 50, 50)


def test_bad_input_raises_naming_the_argument():
    metas = make_metas(1, 2)
    m = LSSBaselineTransform(4, 2, bev_scales=(20, ), **SMALL)
    with pytest.raises(ValueError, match='img_feats'):
        m(torch.randn(1, 2, 3, 4, 4, 8), cams(metas))
    with pytest.raises(ValueError, match='camera_intrinsics'):
        m.forward_bevfusion(torch.randn(1, 2, 4, 4, 8), None, None,
                            torch.eye(4).repeat(1, 3, 1, 1), torch.eye(4).repeat(1, 2, 1, 1),
                            stack_meta(metas, 'img_aug_matrix'))
    with pytest.raises(ValueError, match='z_range'):
        LSSBaselineTransform(4, 2, z_range=(1.0, 0.0))


def test_bev_layout_xy_transposes_the_pooled_grid():
    metas = make_metas(1, 3, img_aug='random', bev_aug=True, seed=4)
    x = torch.randn(1, 3, 8, 4, 8)
    yx = LSSBaselineTransform(8, 5, bev_scales=((20, 40), ), **SMALL).eval()
    xy = LSSBaselineTransform(8, 5, bev_scales=((20, 40), ), bev_layout='xy', **SMALL).eval()
    xy.load_state_dict(yx.state_dict())
    with torch.no_grad():
        out_yx, out_xy = yx(x, cams(metas)).bev, xy(x, cams(metas)).bev
    assert out_yx.shape == (1, 5, 20, 40) and out_xy.shape == (1, 5, 40, 20)
    torch.testing.assert_close(out_xy, out_yx.transpose(-1, -2))
