"""GaussianLSSTransform(spread='predicted'): the paper's "directly predict the extent" ablation
(Figure 4's red dot). The spread along the ray is a regressed extent, not the depth
distribution's standard deviation; the mean is still the distribution's."""
from __future__ import annotations

import pytest
import torch
from test_gaussian_lss import SMALL, bins, small_rays
from vt_helpers import cams, fused, make_metas

from projects.GaussianLSS.gaussianlss.view_transforms import GaussianLSSTransform
from projects.GaussianLSS.gaussianlss.geometry import depth_moments


def _trainable(m) -> int:
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


def test_default_is_uncertainty_and_predicted_adds_one_output_channel():
    torch.manual_seed(0)
    default = GaussianLSSTransform(8, 6, bev_scales=(20, ), **SMALL)
    torch.manual_seed(0)
    explicit = GaussianLSSTransform(8, 6, bev_scales=(20, ), spread='uncertainty', **SMALL)
    torch.manual_seed(0)
    pred = GaussianLSSTransform(8, 6, bev_scales=(20, ), spread='predicted', **SMALL)
    assert default.spread == 'uncertainty'
    assert default.depth_branch[-1].out_channels == 64
    assert pred.depth_branch[-1].out_channels == 65
    # the default builds the same parameters (same init order, same values) as spelled out
    sd_d, sd_e = default.state_dict(), explicit.state_dict()
    assert sd_d.keys() == sd_e.keys() and all(torch.equal(sd_d[k], sd_e[k]) for k in sd_d)
    # one more output channel of the depth branch's last 1x1 conv: mid_channels weights + bias
    assert _trainable(pred) - _trainable(default) == SMALL['mid_channels'] + 1
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random')
    feats, logits, opac = default.predict(x)
    p_feats, p_logits, p_opac, extent = pred.predict(x)
    assert logits.shape == p_logits.shape == (1, 2, 64, 4, 8)
    assert extent.shape == p_opac.shape == (1, 2, 4, 8) and bool((extent > 0).all())
    assert default(x, cams(metas)).bev.shape == pred(x, cams(metas)).bev.shape == \
        (1, 6, 20, 20)


def _same_mean_pair():
    """Two depth distributions with the same mean (bin 30's centre) and different variances:
    half on bins 10 and 50, half on bins 25 and 35 (equal spacing: the same mean)."""
    wide = torch.zeros(1, 2, 64, 4, 8, dtype=torch.float64)
    wide[:, :, 10] = wide[:, :, 50] = 0.5
    narrow = torch.zeros_like(wide)
    narrow[:, :, 25] = narrow[:, :, 35] = 0.5
    m_w, v_w = depth_moments(wide, bins())
    m_n, v_n = depth_moments(narrow, bins())
    torch.testing.assert_close(m_w, m_n)
    assert bool((v_w > 10 * v_n).all())
    return wide, narrow


def test_predicted_spread_ignores_the_distributions_variance():
    """Same mean, different variance, same extent: the same BEV map with spread='predicted';
    the same pair gives different maps with spread='uncertainty' (so the check can fail)."""
    rays, _ = small_rays()
    wide, narrow = _same_mean_pair()
    torch.manual_seed(1)
    feats = torch.randn(1, 2, 3, 4, 8, dtype=torch.float64)
    opac = torch.full((1, 2, 4, 8), 0.6, dtype=torch.float64)
    extent = torch.rand(1, 2, 4, 8, dtype=torch.float64) * 3 + 0.5
    pred = GaussianLSSTransform(4, 3, bev_scales=(100, ), spread='predicted', **SMALL).double()
    out_w, aux_w = fused(pred, pred.splat(feats, wide, opac, rays, extent))
    var_used = aux_w.depth_var
    out_n, _ = fused(pred, pred.splat(feats, narrow, opac, rays, extent))
    assert out_w.abs().sum() > 0
    torch.testing.assert_close(out_w, out_n, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(var_used, extent.square())
    torch.testing.assert_close(aux_w.depth_extent, extent)
    assert aux_w.depth_var_distribution is not None
    unc = GaussianLSSTransform(4, 3, bev_scales=(100, ), **SMALL).double()
    u_w, _ = fused(unc, unc.splat(feats, wide, opac, rays))
    u_n, _ = fused(unc, unc.splat(feats, narrow, opac, rays))
    assert (u_w - u_n).abs().max() > 1e-3
    # and the extent is used: a larger extent spreads the same Gaussians out
    out_big, _ = fused(pred, pred.splat(feats, wide, opac, rays, extent * 4))
    assert (out_big - out_w).abs().max() > 1e-3


def test_predicted_spread_matches_uncertainty_when_the_extent_is_sigma():
    """With the extent set to the distribution's standard deviation the two modes splat the
    same Gaussians: 'predicted' changes where the spread comes from, nothing else."""
    rays, _ = small_rays()
    torch.manual_seed(2)
    probs = torch.randn(1, 2, 64, 4, 8, dtype=torch.float64).mul(2).softmax(2)
    feats = torch.randn(1, 2, 3, 4, 8, dtype=torch.float64)
    opac = torch.rand(1, 2, 4, 8, dtype=torch.float64)
    _, var = depth_moments(probs, bins())
    unc = GaussianLSSTransform(4, 3, bev_scales=(50, 100), **SMALL).double()
    pred = GaussianLSSTransform(4, 3, bev_scales=(50, 100), spread='predicted', **SMALL).double()
    pred.fusion.load_state_dict(unc.fusion.state_dict())
    torch.testing.assert_close(fused(pred, pred.splat(feats, probs, opac, rays, var.sqrt()))[0],
                               fused(unc, unc.splat(feats, probs, opac, rays))[0])


def test_predicted_forward_backward_reaches_the_extent_channel():
    metas = make_metas(2, 3, img_aug='random', bev_aug=True)
    m = GaussianLSSTransform(8, 6, bev_scales=(10, 20, 40), spread='predicted', **SMALL)
    x = torch.randn(2, 3, 8, 4, 8, requires_grad=True)
    out, aux = m(x, cams(metas))
    assert out.shape == (2, 6, 40, 40)
    assert aux.depth_extent.shape == aux.depth_var.shape == (2, 3, 4, 8)
    torch.testing.assert_close(aux.depth_var, aux.depth_extent.square())
    (out * torch.randn_like(out)).sum().backward()
    last = m.depth_branch[-1]
    assert last.weight.grad[64].abs().sum() > 0  # the extent channel
    assert last.bias.grad[64] != 0
    assert last.weight.grad[:64].abs().sum() > 0  # the logits (through the mean)
    for name in ('feat_branch', 'opacity_branch'):
        assert getattr(m, name)[-1].weight.grad.abs().sum() > 0, name
    assert x.grad.abs().sum() > 0


def test_extent_channel_does_not_enter_the_depth_distribution():
    """Changing only the extent channel's output leaves the depth distribution (and its mean)
    unchanged and changes the map; changing only the logits' spread around a fixed mean leaves
    the map unchanged."""
    metas = make_metas(1, 2, img_aug='fit')
    m = GaussianLSSTransform(4, 2, bev_scales=(100, ), spread='predicted', mid_channels=None,
                             num_res_blocks=0, image_size=SMALL['image_size']).double()
    x = torch.randn(1, 2, 4, 4, 8, dtype=torch.float64)
    with torch.no_grad():
        m.depth_branch.weight.zero_()
        m.depth_branch.bias.fill_(-30.0)
        m.depth_branch.bias[[10, 50]] = 0.0  # wide: bins 10 and 50
        m.opacity_branch.weight.zero_()
        m.opacity_branch.bias.fill_(1.0)
    out_wide, aux_wide = m(x, cams(metas))
    depth_wide = aux_wide.depth.clone()
    with torch.no_grad():
        m.depth_branch.bias[[10, 50]] = -30.0
        m.depth_branch.bias[[25, 35]] = 0.0  # narrow: bins 25 and 35, same mean
    out_narrow = m(x, cams(metas)).bev
    torch.testing.assert_close(out_wide, out_narrow, rtol=1e-9, atol=1e-12)
    with torch.no_grad():
        m.depth_branch.bias[64] = 3.0  # a larger extent
    out_ext, aux_ext = m(x, cams(metas))
    torch.testing.assert_close(aux_ext.depth.sum(2), torch.ones_like(depth_wide.sum(2)))
    assert not torch.equal(aux_ext.depth, depth_wide)  # narrow, not wide
    assert (out_ext - out_narrow).abs().max() > 1e-3


def test_invalid_spread_and_extent_arguments_raise():
    with pytest.raises(ValueError, match="spread must be one of .*'uncertainty'.*'predicted'"):
        GaussianLSSTransform(4, 2, spread='fixed', **SMALL)
    with pytest.raises(ValueError, match='spread'):
        GaussianLSSTransform(4, 2, spread=None, **SMALL)
    rays, _ = small_rays()
    feats = torch.zeros(1, 2, 2, 4, 8, dtype=torch.float64)
    probs = torch.full((1, 2, 64, 4, 8), 1 / 64, dtype=torch.float64)
    opac = torch.full((1, 2, 4, 8), 0.5, dtype=torch.float64)
    pred = GaussianLSSTransform(4, 2, bev_scales=(20, ), spread='predicted', **SMALL).double()
    with pytest.raises(ValueError, match="spread='predicted' needs extent"):
        pred.splat(feats, probs, opac, rays)
    with pytest.raises(ValueError, match="spread='predicted' needs extent"):
        pred.splat(feats, probs, opac, rays, torch.ones(1, 2, 4, 7, dtype=torch.float64))
    unc = GaussianLSSTransform(4, 2, bev_scales=(20, ), **SMALL).double()
    with pytest.raises(ValueError, match="only used with spread='predicted'"):
        unc.splat(feats, probs, opac, rays, torch.ones(1, 2, 4, 8, dtype=torch.float64))


def test_builds_from_the_registry_with_spread():
    from mmdet3d.registry import MODELS
    m = MODELS.build(dict(type='GaussianLSSTransform', in_channels=4, out_channels=2,
                          image_size=SMALL['image_size'], bev_scales=(25, ), mid_channels=8,
                          num_res_blocks=0, spread='predicted'))
    assert m.spread == 'predicted'
    assert m(torch.randn(1, 2, 4, 4, 8), cams(make_metas(1, 2))).bev.shape == (1, 2, 25, 25)
