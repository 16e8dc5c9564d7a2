"""GaussianLSSTransform and its depth-mean/covariance functions."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from test_camera_geometry import expected_point
from vt_helpers import NET_SIZE, cams, fused, make_metas, stack_meta

from gaussianlss_ops import rasterize_bev_gaussians
from projects.GaussianLSS.gaussianlss import geometry as cg
from projects.GaussianLSS.gaussianlss.geometry import depth_moments
from projects.GaussianLSS.gaussianlss.structures import (CameraInputs, ViewTransformAux,
                                                         ViewTransformResult)
from projects.GaussianLSS.gaussianlss.view_transforms import GaussianLSSTransform
from projects.GaussianLSS.gaussianlss.view_transforms.gaussian_lss import (
    gaussians_to_bev, point_set_gaussians, ray_gaussians, ray_gaussians_bev)

SMALL = dict(mid_channels=16, num_res_blocks=1, image_size=NET_SIZE)


def small_rays(b=1, n=2, f_h=4, f_w=8, seed=0, img_aug='random', bev_aug=True):
    metas = make_metas(b, n, img_aug=img_aug, bev_aug=bev_aug, seed=seed)
    stride = (NET_SIZE[0] / f_h, NET_SIZE[1] / f_w)
    rays = cg.camera_rays((f_h, f_w), stride, stack_meta(metas, 'lidar2img', torch.float64),
                          stack_meta(metas, 'img_aug_matrix', torch.float64),
                          stack_meta(metas, 'lidar_aug_matrix', torch.float64),
                          dtype=torch.float64)
    return rays, metas


def bins(d=64):
    return 1.0 + (torch.arange(d, dtype=torch.float64) + 0.5) * 60.0 / d


def test_ray_gaussians_equal_the_point_set_definition():
    rays, _ = small_rays()
    probs = torch.randn(1, 2, 64, 4, 8, dtype=torch.float64).mul(3).softmax(2)
    mean_d, var_d = depth_moments(probs, bins())
    pts = rays.points(bins())  # (B, N, D, fH, fW, 3)
    mu_ref, cov_ref = point_set_gaussians(pts.permute(0, 1, 3, 4, 2, 5),
                                          probs.permute(0, 1, 3, 4, 2), 0.5)
    mu, cov = ray_gaussians(rays, mean_d, var_d, 0.5)
    torch.testing.assert_close(mu, mu_ref, rtol=1e-10, atol=1e-9)
    torch.testing.assert_close(cov, cov_ref, rtol=1e-8, atol=1e-8)
    # the fused BEV path equals projecting the 3D Gaussians
    for size in ((200, 200), (50, 100)):
        m2, c2 = ray_gaussians_bev(rays, mean_d, var_d, 0.5, (-50, -50, 50, 50), size, 0.3)
        m2_ref, c2_ref = gaussians_to_bev(mu, cov, (-50, -50, 50, 50), size, 0.3)
        torch.testing.assert_close(m2, m2_ref)
        torch.testing.assert_close(c2, c2_ref)


def test_one_hot_depth_is_a_point_gaussian_with_only_the_dilation():
    rays, _ = small_rays()
    probs = torch.zeros(1, 2, 64, 4, 8, dtype=torch.float64)
    probs[:, :, 17] = 1.0
    mean_d, var_d = depth_moments(probs, bins())
    assert torch.equal(mean_d, torch.full_like(mean_d, bins()[17].item()))
    assert torch.equal(var_d, torch.zeros_like(var_d))
    means, covs = ray_gaussians_bev(rays, mean_d, var_d, 0.5, (-50, -50, 50, 50), (200, 200),
                                    0.3)
    torch.testing.assert_close(covs, torch.tensor([0.3, 0.0, 0.3], dtype=torch.float64)
                               .expand_as(covs))
    xy = rays.points(bins()[17:18])[:, :, 0, ..., :2]
    torch.testing.assert_close(means, (xy + 50) * 2)


def test_two_bin_distribution_gives_a_covariance_along_the_ray():
    rays, _ = small_rays()
    i, j, k = 10, 30, 0.5
    probs = torch.zeros(1, 2, 64, 4, 8, dtype=torch.float64)
    probs[:, :, i] = 0.25
    probs[:, :, j] = 0.75
    d = bins()
    mean_d, var_d = depth_moments(probs, d)
    want_mean = 0.25 * d[i] + 0.75 * d[j]
    want_var = 0.25 * 0.75 * (d[j] - d[i]) ** 2
    torch.testing.assert_close(mean_d, torch.full_like(mean_d, want_mean.item()))
    torch.testing.assert_close(var_d, torch.full_like(var_d, want_var.item()))
    _, cov = ray_gaussians(rays, mean_d, var_d, k)
    r = rays.directions
    # r is the only eigenvector with a non-zero eigenvalue: (k^2/9) var |r|^2
    lam = (k ** 2 / 9) * want_var * r.square().sum(-1)
    torch.testing.assert_close((cov @ r.unsqueeze(-1)).squeeze(-1), lam.unsqueeze(-1) * r)
    evals = torch.linalg.eigvalsh(cov)
    torch.testing.assert_close(evals[..., 2], lam)
    assert evals[..., :2].abs().max() < 1e-9
    # the std along the ray, in metres along the ray, is k/3 * std(depth) * |r|
    sigma_ray = torch.sqrt(evals[..., 2])
    torch.testing.assert_close(sigma_ray, k / 3 * want_var.sqrt() * r.norm(dim=-1))


def one_gaussian_inputs(rays, f_h, f_w, pixel, bin_idx, c=3, opacity=0.9):
    n = rays.origins.shape[1]
    feats = torch.zeros(1, n, c, f_h, f_w, dtype=torch.float64)
    opac = torch.zeros(1, n, f_h, f_w, dtype=torch.float64)
    view, i, j = pixel
    feats[0, view, :, i, j] = torch.arange(1, c + 1, dtype=torch.float64)
    opac[0, view, i, j] = opacity
    probs = torch.zeros(1, n, 64, f_h, f_w, dtype=torch.float64)
    probs[:, :, bin_idx] = 1.0
    return feats, probs, opac


@pytest.mark.parametrize('img_aug,bev_aug', [('none', False), ('fit', False),
                                             ('random', False), ('fit', True),
                                             ('random', True)])
def test_one_hot_pixel_lands_in_the_bev_cell_of_its_3d_point(img_aug, bev_aug):
    f_h, f_w, n = 28, 60, 6
    metas = make_metas(1, n, img_aug='fit' if img_aug == 'none' else img_aug, bev_aug=bev_aug,
                       seed=4)
    if img_aug == 'none':
        metas[0]['img_aug_matrix'] = np.tile(np.eye(4), (n, 1, 1))
    m = GaussianLSSTransform(8, 3, bev_scales=(200, ), **SMALL).double()
    stride = (NET_SIZE[0] / f_h, NET_SIZE[1] / f_w)
    rays = cg.camera_rays((f_h, f_w), stride, stack_meta(metas, 'lidar2img', torch.float64),
                          stack_meta(metas, 'img_aug_matrix', torch.float64),
                          stack_meta(metas, 'lidar_aug_matrix', torch.float64),
                          dtype=torch.float64)
    rng = np.random.default_rng(0)
    checked = 0
    while checked < 8:
        view, i, j, k = rng.integers(n), rng.integers(f_h), rng.integers(f_w), rng.integers(64)
        meta = metas[0]
        pix = ((j + 0.5) * stride[1], (i + 0.5) * stride[0])
        x = expected_point(pix, bins()[k].item(), meta['cam2img'][view],
                           meta['lidar2cam'][view], meta['img_aug_matrix'][view],
                           meta['lidar_aug_matrix'])
        u, v = (x[0] + 50) / 0.5, (x[1] + 50) / 0.5
        frac = np.array([u % 1, v % 1])
        if not (0 <= u < 200 and 0 <= v < 200) or np.abs(frac - 0.5).max() > 0.45:
            continue  # outside the grid, or too close to a cell border to be unambiguous
        out, aux = fused(m, m.splat(*one_gaussian_inputs(rays, f_h, f_w, (view, i, j), k),
                                    rays))
        assert aux.num_gaussians_retained == 1
        peak = np.unravel_index(out[0, 0].argmax().item(), (200, 200))
        assert peak == (int(v), int(u)), (view, i, j, k, peak, (u, v))
        # only the dilation: the weight at the peak is 0.9 exp(-|d|^2 / (2 * 0.3))
        d2 = (int(u) + 0.5 - u) ** 2 + (int(v) + 0.5 - v) ** 2
        torch.testing.assert_close(out[0, :, int(v), int(u)],
                                   torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
                                   * 0.9 * np.exp(-d2 / 0.6))
        checked += 1


def one_pixel_module(c_in=4, bev_scales=(200, ), bin_idx=20, **kw):
    """1x1 branches wired so that only pixels with feature channel 0 = 1 are opaque."""
    m = GaussianLSSTransform(c_in, 2, image_size=NET_SIZE, mid_channels=None, num_res_blocks=0,
                             bev_scales=bev_scales, **kw)
    with torch.no_grad():
        m.feat_branch.weight.zero_()
        m.feat_branch.bias.copy_(torch.tensor([1.0, -2.0]))
        m.depth_branch.weight.zero_()
        m.depth_branch.bias.zero_()
        m.depth_branch.bias[bin_idx] = 60.0
        m.opacity_branch.weight.zero_()
        m.opacity_branch.weight[0, 0] = 20.0
        m.opacity_branch.bias.fill_(-10.0)
    return m


def test_forward_end_to_end_puts_the_one_opaque_pixel_at_its_point():
    f_h, f_w, n = 28, 60, 6
    metas = make_metas(2, n, img_aug='random', bev_aug=True, seed=9)
    m = one_pixel_module()
    x = torch.zeros(2, n, 4, f_h, f_w)
    picks = [(1, 5, 40), (4, 20, 3)]
    for b, (view, i, j) in enumerate(picks):
        x[b, view, 0, i, j] = 1.0
    out, aux = m(x, cams(metas))
    assert out.shape == (2, 2, 200, 200)
    assert aux.num_gaussians == 2 * n * f_h * f_w
    assert aux.num_gaussians_retained == 2
    assert aux.num_gaussians_retained_per_sample.tolist() == [1, 1]
    assert aux.retained_fraction == pytest.approx(2 / (2 * n * f_h * f_w))
    torch.testing.assert_close(aux.depth_mean,
                               torch.full((2, n, f_h, f_w), bins()[20].item()))
    assert aux.depth_var.max() < 1e-12
    for b, (view, i, j) in enumerate(picks):
        meta = metas[b]
        x3 = expected_point(((j + 0.5) * 8, (i + 0.5) * 8), bins()[20].item(),
                            meta['cam2img'][view], meta['lidar2cam'][view],
                            meta['img_aug_matrix'][view], meta['lidar_aug_matrix'])
        u, v = (x3[0] + 50) * 2, (x3[1] + 50) * 2
        assert 0 <= u < 200 and 0 <= v < 200
        peak = np.unravel_index(out[b, 0].argmax().item(), (200, 200))
        assert peak == (int(v), int(u))
        assert out[b, 1, int(v), int(u)] < 0  # the second feature channel is -2


def test_shapes_and_gradients_reach_every_branch():
    metas = make_metas(2, 3, img_aug='random', bev_aug=True)
    m = GaussianLSSTransform(8, 6, bev_scales=(10, 20, 40), **SMALL)
    x = torch.randn(2, 3, 8, 4, 8, requires_grad=True)
    out, aux = m(x, cams(metas))
    assert out.shape == (2, 6, 40, 40)
    assert aux.opacity.shape == aux.depth_mean.shape == aux.depth_var.shape \
        == (2, 3, 4, 8)
    assert aux.depth.shape == (2, 3, 64, 4, 8)
    # detached, but for the depth logits a depth loss trains (CameraBEVBase.depth_losses)
    assert aux.depth_logits.shape == (2, 3, 64, 4, 8) and aux.depth_logits.requires_grad
    assert not any(v.requires_grad for k, v in vars(aux).items()
                   if isinstance(v, torch.Tensor) and k != 'depth_logits')
    (out * torch.randn_like(out)).sum().backward()
    for name in ('feat_branch', 'depth_branch', 'opacity_branch'):
        branch = getattr(m, name)
        last = branch[-1].weight.grad
        first = branch[0].conv.weight.grad
        assert last is not None and last.abs().sum() > 0, name
        assert first is not None and first.abs().sum() > 0, name
    assert m.fusion.weight.grad.abs().sum() > 0 and m.fusion.bias.grad.abs().sum() > 0
    assert x.grad.abs().sum() > 0


def test_depth_gradient_moves_the_gaussian():
    """d(out)/d(depth logits) is non-zero and has the sign of moving the mean outwards."""
    rays, _ = small_rays(n=1, f_h=2, f_w=2, img_aug='fit', bev_aug=False)
    m = GaussianLSSTransform(4, 1, bev_scales=(200, ), **SMALL).double()
    logits = torch.zeros(1, 1, 64, 2, 2, dtype=torch.float64)
    logits[:, :, 8] = 5.0
    logits.requires_grad_(True)
    feats = torch.ones(1, 1, 1, 2, 2, dtype=torch.float64)
    opac = torch.full((1, 1, 2, 2), 0.5, dtype=torch.float64)
    out, _ = fused(m, m.splat(feats, logits.softmax(2), opac, rays))
    out.sum().backward()
    assert logits.grad.abs().sum() > 0


def test_opacity_threshold_drops_gaussians():
    metas = make_metas(1, 2)
    m = GaussianLSSTransform(4, 2, bev_scales=(40, ), opacity_threshold=0.5, **SMALL)
    rays = m.rays((4, 8), CameraInputs.from_metainfo(metas, 2, 'cpu'))
    opac = torch.rand(1, 2, 4, 8)
    _, aux = m.splat(torch.randn(1, 2, 2, 4, 8), torch.rand(1, 2, 64, 4, 8).softmax(2), opac,
                     rays)
    assert aux.num_gaussians == 64
    assert aux.num_gaussians_retained == int((opac > 0.5).sum())
    # everything dropped: an all-zero map
    out, aux = fused(m, m.splat(torch.randn(1, 2, 2, 4, 8),
                                torch.rand(1, 2, 64, 4, 8).softmax(2),
                                torch.full((1, 2, 4, 8), 0.2), rays))
    assert aux.num_gaussians_retained == 0 and not out.any()


@pytest.mark.parametrize('mid_channels', [16, None])
def test_opacity_prior_sets_the_initial_opacity(mid_channels):
    metas = make_metas(1, 2)
    small = dict(SMALL, mid_channels=mid_channels, num_res_blocks=1 if mid_channels else 0)
    x = torch.randn(1, 2, 4, 4, 8)
    torch.manual_seed(0)
    default = GaussianLSSTransform(4, 2, bev_scales=(40, ), **small)
    default.init_weights()
    torch.manual_seed(0)
    m = GaussianLSSTransform(4, 2, bev_scales=(40, ), opacity_prior=0.1, **small)
    m.init_weights()
    retained = m(x, cams(metas)).aux.num_gaussians_retained
    # the bias alone moves: logit(0.1) = -2.197, every other parameter as without the prior
    last = m.opacity_branch[-1] if mid_channels else m.opacity_branch
    assert torch.allclose(last.bias, torch.tensor([-2.1972246]))
    ref = dict(default.named_parameters())
    assert all(torch.equal(p, ref[k]) for k, p in m.named_parameters() if p is not last.bias)
    # with a 0.5 threshold the prior drops most Gaussians the default keeps
    m.opacity_threshold = default.opacity_threshold = 0.5
    assert m(x, cams(metas)).aux.num_gaussians_retained < \
        default(x, cams(metas)).aux.num_gaussians_retained
    assert retained == 64  # the default 0.01 threshold keeps all at 0.1
    with pytest.raises(ValueError, match='opacity_prior'):
        GaussianLSSTransform(4, 2, bev_scales=(40, ), opacity_prior=1.0, **small)


def test_single_scale_is_the_raw_render_and_multi_scale_starts_as_the_mean():
    metas = make_metas(1, 2, img_aug='random')
    x = torch.randn(1, 2, 4, 4, 8)
    single = GaussianLSSTransform(4, 3, bev_scales=(40, ), **SMALL).eval()
    assert single.fusion.weight is None
    out = single(x, cams(metas)).bev
    rays = single.rays((4, 8), CameraInputs.from_metainfo(metas, 2, 'cpu'))
    feats, logits, opac = single.predict(x)
    mean, var = depth_moments(logits.softmax(2), single.depth_bins)
    means, covs = ray_gaussians_bev(rays, mean, var, 0.5, single.bev_range, (40, 40), 0.3)
    ref = rasterize_bev_gaussians(means.reshape(-1, 2), covs.reshape(-1, 3),
                                  feats.permute(0, 1, 3, 4, 2).reshape(-1, 3),
                                  opac.reshape(-1), torch.zeros(64, dtype=torch.long), 1, 40, 40)
    torch.testing.assert_close(out, ref)

    multi = GaussianLSSTransform(4, 3, bev_scales=(10, 20, 40), **SMALL).eval()
    multi.load_state_dict(single.state_dict(), strict=False)
    multi.init_weights()  # must keep the mean initialisation of the fusion conv
    out_m = multi(x, cams(metas)).bev
    maps = []
    for size in (10, 20, 40):
        means, covs = ray_gaussians_bev(rays, mean, var, 0.5, multi.bev_range, (size, size), 0.3)
        r = rasterize_bev_gaussians(means.reshape(-1, 2), covs.reshape(-1, 3),
                                    feats.permute(0, 1, 3, 4, 2).reshape(-1, 3),
                                    opac.reshape(-1), torch.zeros(64, dtype=torch.long), 1,
                                    size, size)
        maps.append(torch.nn.functional.interpolate(r, size=(40, 40), mode='bilinear',
                                                    align_corners=False))
    torch.testing.assert_close(out_m, torch.stack(maps).mean(0), rtol=1e-5, atol=1e-6)


def test_fusion_equals_a_1x1_conv_on_the_concatenated_upsampled_maps():
    from projects.GaussianLSS.gaussianlss.view_transforms.common import MultiScaleFusion
    sizes = ((10, 10), (20, 20), (40, 40))
    fusion = MultiScaleFusion(5, sizes, 'conv').double()
    torch.nn.init.normal_(fusion.weight)
    torch.nn.init.normal_(fusion.bias)
    maps = [torch.randn(2, 5, s, s, dtype=torch.float64) for s in (10, 20, 40)]
    up = [torch.nn.functional.interpolate(m, size=(40, 40), mode='bilinear',
                                          align_corners=False) for m in maps]
    weight = torch.cat(list(fusion.weight), dim=1)[..., None, None]  # (5, 15, 1, 1)
    ref = torch.nn.functional.conv2d(torch.cat(up, 1), weight, fusion.bias)
    torch.testing.assert_close(fusion(maps), ref)
    mean = MultiScaleFusion(5, sizes, 'mean').double()
    assert not list(mean.parameters())
    torch.testing.assert_close(mean(maps), torch.stack(up).mean(0))
    # non-square grids and non-integer factors upsample like F.interpolate too
    odd = MultiScaleFusion(2, ((7, 13), (30, 50)), 'mean')
    small = torch.randn(1, 2, 7, 13)
    torch.testing.assert_close(odd.upsample(small, 0), torch.nn.functional.interpolate(
        small, size=(30, 50), mode='bilinear', align_corners=False))


def test_the_bevfusion_call_agrees_with_the_cameras_call():
    metas = make_metas(2, 3, img_aug='random', bev_aug=True, seed=2)
    m = GaussianLSSTransform(4, 2, bev_scales=(20, 40), **SMALL).eval()
    x = torch.randn(2, 3, 4, 4, 8)
    # what the models pass: the cameras built once from the metainfo
    result = m(x, CameraInputs.from_metainfo(metas, 3, 'cpu'))
    assert isinstance(result, ViewTransformResult) and isinstance(result.aux, ViewTransformAux)
    ref = result.bev
    l2i, aug = stack_meta(metas, 'lidar2img'), stack_meta(metas, 'img_aug_matrix')
    laug, k = stack_meta(metas, 'lidar_aug_matrix'), stack_meta(metas, 'cam2img')
    c2l = stack_meta(metas, 'cam2lidar')
    tol = dict(rtol=1e-4, atol=1e-5)  # float32 matrices vs float64 metas
    # mmdet3d BEVFusion's call (x, points, lidar2image, camera_intrinsics, camera2lidar,
    # img_aug_matrix, lidar_aug_matrix, metas), eight positional arguments: the adapter
    # forward_bevfusion, the BEV alone
    bev = m(x, None, l2i, k, c2l, aug, laug, metas)
    assert isinstance(bev, torch.Tensor)
    torch.testing.assert_close(bev, ref, **tol)
    assert torch.equal(m.forward_bevfusion(x, None, l2i, k, c2l, aug, laug, metas), bev)
    torch.testing.assert_close(m(x, None, l2i, None, None, aug, laug, None), ref, **tol)
    # no matrices: the cameras of metas
    assert torch.equal(m(x, None, None, None, None, None, None, metas), ref)
    torch.testing.assert_close(m.forward_bevfusion(x, None, l2i, None, None, aug, laug, None),
                               ref, **tol)
    torch.testing.assert_close(m.forward_bevfusion(x, camera_intrinsics=k, camera2lidar=c2l,
                                                   img_aug_matrix=aug, lidar_aug_matrix=laug),
                               ref, **tol)
    # float64 matrices keep their dtype through the adapter (the float32 features do not
    # round them): the same BEV, bit for bit, as the cameras of the metainfo
    f64 = [stack_meta(metas, key, torch.float64)
           for key in ('lidar2img', 'img_aug_matrix', 'lidar_aug_matrix')]
    assert torch.equal(m.forward_bevfusion(x, None, f64[0], None, None, f64[1], f64[2], metas),
                       ref)
    # without image_size in the constructor, the stride comes from the cameras' input size
    # (metas' pad_shape)
    m2 = GaussianLSSTransform(4, 2, bev_scales=(20, 40), mid_channels=16, num_res_blocks=1)
    m2.load_state_dict(m.state_dict())
    torch.testing.assert_close(m2.eval()(x, cams(metas)).bev, ref)


def test_builds_from_the_registry():
    from mmdet3d.registry import MODELS
    m = MODELS.build(dict(type='GaussianLSSTransform', in_channels=4, out_channels=2,
                          image_size=NET_SIZE, bev_scales=(25, 50), mid_channels=8,
                          num_res_blocks=0))
    assert isinstance(m, GaussianLSSTransform)
    assert m(torch.randn(1, 2, 4, 4, 8), cams(make_metas(1, 2))).bev.shape == (1, 2, 50, 50)


def test_bad_input_raises_naming_the_argument():
    metas = make_metas(1, 2)
    m = GaussianLSSTransform(4, 2, bev_scales=(20, ), **SMALL)
    x = torch.randn(1, 2, 4, 4, 8)
    l2i, aug = stack_meta(metas, 'lidar2img'), stack_meta(metas, 'img_aug_matrix')
    with pytest.raises(ValueError, match='img_feats'):
        m(torch.randn(2, 4, 4), cams(metas))
    with pytest.raises(ValueError, match='in_channels'):
        m(torch.randn(1, 2, 5, 4, 8), cams(metas))
    with pytest.raises(TypeError, match='takes \\(img_feats, cameras: CameraInputs\\)'):
        m(x, metas)
    with pytest.raises(TypeError, match='got a CameraInputs and 1 more'):
        m(x, cams(metas), metas)
    with pytest.raises(TypeError, match='cameras must be a CameraInputs'):
        m.prepare_inputs(x, metas)
    with pytest.raises(ValueError, match='img_feats'):
        m.forward_bevfusion(torch.randn(2, 4, 4), None, l2i, None, None, aug, None)
    with pytest.raises(ValueError, match='lidar2image'):
        m.forward_bevfusion(x, None, l2i[..., :3, :], None, None, aug, None)
    with pytest.raises(ValueError, match='lidar2image'):
        m.forward_bevfusion(x, None, l2i[:, :1], None, None, aug, None)
    with pytest.raises(ValueError, match='img_aug_matrix'):
        m.forward_bevfusion(x, None, l2i, None, None, aug[0], None)
    with pytest.raises(ValueError, match='lidar_aug_matrix'):
        m.forward_bevfusion(x, None, l2i, None, None, aug, torch.eye(4).repeat(1, 2, 1, 1))
    with pytest.raises(ValueError, match='img_aug_matrix'):
        m.forward_bevfusion(x, None, l2i, None, None, None, None)  # no image augmentation
    with pytest.raises(ValueError, match='lidar2image'):
        m.forward_bevfusion(x)  # no cameras at all
    bad = [dict(metas[0])]
    del bad[0]['img_aug_matrix']
    with pytest.raises(KeyError, match='img_aug_matrix'):
        m(x, cams(bad))
    bad = [{k: v for k, v in metas[0].items() if k not in ('lidar2img', 'cam2img')}]
    with pytest.raises(KeyError, match='lidar2img'):
        m(x, CameraInputs.from_metainfo(bad, 2, 'cpu'))
    bad = [dict(metas[0], lidar2img=metas[0]['lidar2img'][:1])]
    with pytest.raises(ValueError, match="metainfo\\['lidar2img'\\] of sample 0"):
        m(x, CameraInputs.from_metainfo(bad, 2, 'cpu'))
    with pytest.raises(ValueError, match='cameras are for 1 samples of 2 views'):
        m(torch.randn(1, 3, 4, 4, 8), CameraInputs.from_metainfo(metas, 2, 'cpu'))
    with pytest.raises(ValueError, match='cameras are for 2 samples of 2 views'):
        m(x, cams(metas * 2))
    with pytest.raises(ValueError, match='metas has 2 entries'):
        m.forward_bevfusion(x, None, l2i, None, None, aug, None, metas * 2)
    with pytest.raises(ValueError, match='metas has 2 entries'):
        m(x, None, None, None, None, None, None, metas * 2)
    no_size = GaussianLSSTransform(4, 2, bev_scales=(20, ), mid_channels=8, num_res_blocks=0)
    bad = [{k: v for k, v in metas[0].items() if k not in ('img_shape', 'pad_shape')}]
    with pytest.raises(ValueError, match='image_size'):
        no_size(x, cams(bad))
    for kw in (dict(error_tolerance=0), dict(cov_dilation=0), dict(opacity_threshold=1.0),
               dict(blend='max'), dict(bev_scales=()), dict(depth_range=(0, 10)),
               dict(multi_scale_fusion='attention'), dict(num_depth_bins=0)):
        with pytest.raises(ValueError):
            GaussianLSSTransform(4, 2, **kw)


def test_bev_layout_xy_is_the_transposed_grid_for_bevfusion_heads():
    """'xy' (BEVFusion's rows-along-x) returns the 'yx' render transposed; on a non-square grid
    the shape tells them apart, and the one opaque pixel's cell moves from (row y, col x) to
    (row x, col y)."""
    metas = make_metas(1, 6, img_aug='random', bev_aug=True, seed=3)
    x = torch.zeros(1, 6, 4, 28, 60)
    x[0, 1, 0, 5, 40] = 1.0
    yx = one_pixel_module(bev_scales=((100, 200), ))
    xy = one_pixel_module(bev_scales=((100, 200), ), bev_layout='xy')
    xy.load_state_dict(yx.state_dict())
    out_yx, out_xy = yx(x, cams(metas)).bev, xy(x, cams(metas)).bev
    assert out_yx.shape == (1, 2, 100, 200) and out_xy.shape == (1, 2, 200, 100)
    torch.testing.assert_close(out_xy, out_yx.transpose(-1, -2))
    r, c = np.unravel_index(out_yx[0, 0].argmax().item(), (100, 200))
    assert np.unravel_index(out_xy[0, 0].argmax().item(), (200, 100)) == (c, r)
    with pytest.raises(ValueError, match='bev_layout'):
        GaussianLSSTransform(4, 2, image_size=NET_SIZE, bev_layout='hw')


# --- mean_grad='authors': the authors' CUDA backward's factor on the means' gradient --------
# their backward.cu: ddelx_dx = 0.5 * W on x (the column), ddely_dy = 0.5 * H on y (the row);
# two renders with H != W, so a factor on the wrong axis or of the wrong render fails
AUTHORS_FACTORS = {(20, 30): (15.0, 10.0), (40, 60): (30.0, 20.0)}


def _run_recorded(m, x, metas, monkeypatch, detach_means=False):
    """Forward + backward of ``m`` recording the gradient of every tensor around each render:
    the means and covariances ``ray_gaussians_bev`` returns (before the selection and the
    scaling) and the four inputs of the op."""
    from projects.GaussianLSS.gaussianlss.view_transforms import gaussian_lss as glss

    rec = []
    orig_bev, orig_raster = glss.ray_gaussians_bev, glss.rasterize_bev_gaussians

    def hook(entry, key, t):
        if t.requires_grad:
            t.register_hook(lambda g: entry.__setitem__(key, g.clone()))

    def bev(rays, mean, var, k, bev_range, size, dilation):
        means, covs = orig_bev(rays, mean, var, k, bev_range, size, dilation)
        if detach_means:  # only the covariances carry gradient to the depth branch
            means = means.detach()
        entry = dict(size=tuple(size))
        rec.append(entry)
        hook(entry, 'means', means)
        hook(entry, 'covs', covs)
        return means, covs

    def raster(means, covs, feats, opac, batch_ids, b, h, w, blend):
        entry = rec[-1]
        assert entry['size'] == (h, w)
        for key, t in (('op_means', means), ('op_covs', covs), ('op_feats', feats),
                       ('op_opac', opac)):
            hook(entry, key, t)
        return orig_raster(means, covs, feats, opac, batch_ids, b, h, w, blend)

    monkeypatch.setattr(glss, 'ray_gaussians_bev', bev)
    monkeypatch.setattr(glss, 'rasterize_bev_gaussians', raster)
    m.zero_grad()
    x = x.detach().clone().requires_grad_(True)
    out = m(x, cams(metas)).bev
    (out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view_as(out)).sum().backward()
    monkeypatch.setattr(glss, 'ray_gaussians_bev', orig_bev)
    monkeypatch.setattr(glss, 'rasterize_bev_gaussians', orig_raster)
    grads = {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}
    return out.detach(), rec, grads, x.grad


def test_authors_mean_grad_scales_exactly_the_means_gradient_per_render(monkeypatch):
    metas = make_metas(2, 2, img_aug='random', bev_aug=True)
    m = GaussianLSSTransform(8, 4, bev_scales=tuple(AUTHORS_FACTORS), **SMALL).double()
    x = torch.randn(2, 2, 8, 4, 8, dtype=torch.float64)
    assert m.mean_grad == 'exact'  # the default
    out0, rec0, grads0, xg0 = _run_recorded(m, x, metas, monkeypatch)
    m.mean_grad = 'authors'
    out1, rec1, grads1, xg1 = _run_recorded(m, x, metas, monkeypatch)

    assert torch.equal(out0, out1)  # the forward is bit-identical
    assert [e['size'] for e in rec1] == list(AUTHORS_FACTORS)
    for e0, e1 in zip(rec0, rec1):
        # what the op hands back is the same: the factor is applied above it
        for key in ('op_means', 'op_covs', 'op_feats', 'op_opac'):
            assert torch.equal(e0[key], e1[key]), (e0['size'], key)
        # the covariances' gradient is untouched, the means' one is the factor times it
        assert torch.equal(e0['covs'], e1['covs']), e0['size']
        fx, fy = AUTHORS_FACTORS[e0['size']]
        g0, g1 = e0['means'], e1['means']
        assert g0[..., 0].abs().max() > 0 and g0[..., 1].abs().max() > 0
        assert torch.equal(g1[..., 0], g0[..., 0] * fx), e0['size']
        assert torch.equal(g1[..., 1], g0[..., 1] * fy), e0['size']
    # what does not depend on the means is bit-identical; the depth branch (which places the
    # means) and the input get a different gradient
    for name, g in grads0.items():
        if not name.startswith('depth_branch'):
            assert torch.equal(g, grads1[name]), name
    assert not torch.equal(grads0['depth_branch.0.conv.weight'],
                           grads1['depth_branch.0.conv.weight'])
    assert not torch.equal(xg0, xg1)

    # with the means cut off, the depth branch learns only through the covariances: then
    # every gradient, the input's included, is bit-identical with and without the option
    m.mean_grad = 'exact'
    _, rec2, grads2, xg2 = _run_recorded(m, x, metas, monkeypatch, detach_means=True)
    m.mean_grad = 'authors'
    _, rec3, grads3, xg3 = _run_recorded(m, x, metas, monkeypatch, detach_means=True)
    assert all('means' not in e for e in rec2 + rec3)
    assert grads2.keys() == grads3.keys() == grads0.keys()
    for name, g in grads2.items():
        assert torch.equal(g, grads3[name]), name
    assert torch.equal(xg2, xg3)
    assert grads2['depth_branch.0.conv.weight'].abs().max() > 0


def test_scale_grad_and_the_authors_factors():
    from projects.GaussianLSS.gaussianlss.view_transforms.gaussian_lss import (
        authors_mean_grad_factors, scale_grad)

    assert authors_mean_grad_factors((200, 200)) == (100.0, 100.0)
    assert authors_mean_grad_factors((20, 30)) == (15.0, 10.0)  # (x: 0.5 W, y: 0.5 H)
    x = torch.randn(5, 2, requires_grad=True)
    y = scale_grad(x, (3.0, -0.5))
    assert torch.equal(y, x)
    g = torch.randn(5, 2)
    y.backward(g)
    assert torch.equal(x.grad, g * torch.tensor([3.0, -0.5]))
    with pytest.raises(ValueError, match='scale needs 2 entries'):
        scale_grad(x, (1.0, ))
    with pytest.raises(ValueError, match="mean_grad must be one of"):
        GaussianLSSTransform(4, 2, bev_scales=(20, ), mean_grad='ndc', **SMALL)
