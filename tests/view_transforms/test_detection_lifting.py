"""The lifting options of the authors' detector (HCIS-Lab/GaussianLSS-3D-Detection):
``ray_embedding`` / ``position_embedding`` (MLPs of the ray direction and of the Gaussian's 3D
mean, added to the Gaussian features) and ``bev_convs`` (the post-render conv stack)."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from mmcv.cnn import ConvModule
from test_gaussian_lss import SMALL, bins, small_rays
from torch import nn
from vt_helpers import cams, make_metas

from projects.GaussianLSS.gaussianlss.view_transforms import (GaussianLSSTransform,
                                                              LSSBaselineTransform)
from projects.GaussianLSS.gaussianlss.view_transforms.gaussian_lss import normalise_positions

OPTS = dict(ray_embedding=dict(), position_embedding=dict(), bev_convs=(7, 3))


def _trainable(m) -> int:
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


def _small(**kw):
    return GaussianLSSTransform(8, 6, bev_scales=(20, ), **SMALL, **kw)


def test_default_builds_no_new_modules_and_the_same_parameters():
    torch.manual_seed(0)
    default = _small()
    torch.manual_seed(0)
    explicit = _small(ray_embedding=None, position_embedding=None, bev_convs=None)
    assert default.ray_embed is None and default.pos_embed is None and default.bev_convs is None
    sd_d, sd_e = default.state_dict(), explicit.state_dict()
    assert list(sd_d) == list(sd_e) and all(torch.equal(sd_d[k], sd_e[k]) for k in sd_d)
    assert _trainable(default) == _trainable(explicit)
    assert not any(k.startswith(('ray_embed', 'pos_embed', 'bev_convs')) for k in sd_d)
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random', bev_aug=True)
    assert torch.equal(default(x, cams(metas)).bev, explicit(x, cams(metas)).bev)


def test_authors_detector_settings_parameter_count():
    """Their encoder with the R50 config (FPN 2 x 256 concatenated = 512 in, interm_c 256,
    embed_dims 256, 64 bins, one 200 x 200 render): 7,492,417 trainable parameters, counted
    by instantiating their GaussianLSSTransformerEncoder (with a stub rasteriser)."""
    vt = GaussianLSSTransform(512, 256, image_size=(256, 704), bev_scales=(200, ),
                              mid_channels=256, num_res_blocks=0,
                              branch_conv_bias=(True, True, True), **OPTS)
    counts = {n: _trainable(getattr(vt, n)) for n in
              ('feat_branch', 'depth_branch', 'opacity_branch', 'ray_embed', 'pos_embed',
               'bev_convs', 'fusion')}
    assert counts == dict(feat_branch=1_246_208, depth_branch=1_196_864,
                          opacity_branch=1_180_673, ray_embed=33_536, pos_embed=33_536,
                          bev_convs=3_801_600, fusion=0)
    assert _trainable(vt) == 7_492_417
    # their Conv-BN-ReLU + 1x1 branches: both convs with a bias
    for br in (vt.feat_branch, vt.depth_branch, vt.opacity_branch):
        assert len(br) == 2 and isinstance(br[0], ConvModule)
        assert br[0].conv.bias is not None and br[1].bias is not None
        assert br[0].conv.kernel_size == (3, 3) and br[1].kernel_size == (1, 1)
    # their embeddings: Linear(3, 128) + ReLU + Linear(128, 256)
    for mlp in (vt.ray_embed, vt.pos_embed):
        assert [type(m) for m in mlp] == [nn.Linear, nn.ReLU, nn.Linear]
        assert (mlp[0].in_features, mlp[0].out_features, mlp[2].out_features) == (3, 128, 256)
    # their render convs: 7x7 (no bias) + BN + ReLU + 3x3 (no bias)
    c7, c3 = vt.bev_convs
    assert c7.conv.kernel_size == (7, 7) and c7.conv.bias is None and c7.norm is not None
    assert c7.activate is not None and isinstance(c3, nn.Conv2d) and c3.bias is None
    assert c3.kernel_size == (3, 3) and c3.padding == (1, 1)
    assert vt.position_range == (-50.0, -50.0, -5.0, 50.0, 50.0, 3.0)


def test_shapes_and_layouts():
    x = torch.randn(2, 2, 8, 4, 8)
    metas = make_metas(2, 2, img_aug='random', bev_aug=True)
    vt = GaussianLSSTransform(8, 6, bev_scales=((20, 30), ), **SMALL, **OPTS)
    assert vt(x, cams(metas)).bev.shape == (2, 6, 20, 30)
    vt = GaussianLSSTransform(8, 6, bev_scales=((20, 30), ), bev_layout='xy', **SMALL, **OPTS)
    assert vt(x, cams(metas)).bev.shape == (2, 6, 30, 20)
    vt = _small(ray_embedding=dict(hidden_channels=5))
    assert vt.ray_embed[0].out_features == 5 and vt.pos_embed is None
    assert vt(x, cams(metas)).bev.shape == (2, 6, 20, 20)


def test_embeddings_equal_their_definition():
    """embed() = features + MLP(normalize(X(d_1) - X(d_0))) + MLP(clamp((mu - lo) / (hi - lo)))
    with mu the probability-weighted mean of the bins' points (their construction), computed
    here from the bin points, not from the closed form the module uses."""
    rays, _ = small_rays()
    vt = _small(ray_embedding=dict(), position_embedding=dict(position_range=(-20, -20, -2,
                                                                              20, 20, 2))).double()
    feats = torch.randn(1, 2, 6, 4, 8, dtype=torch.float64)
    probs = torch.randn(1, 2, 64, 4, 8, dtype=torch.float64).mul(3).softmax(2)
    out = vt.embed(feats, probs, rays)
    pts = rays.points(bins())  # (B, N, D, fH, fW, 3)
    direction = F.normalize(pts[:, :, 1] - pts[:, :, 0], dim=-1)
    mu = (probs.unsqueeze(-1) * pts).sum(2)
    lo = torch.tensor([-20.0, -20, -2], dtype=torch.float64)
    hi = torch.tensor([20.0, 20, 2], dtype=torch.float64)
    pos = ((mu - lo) / (hi - lo)).clamp(0, 1)
    assert bool(((pos == 0) | (pos == 1)).any()) and bool(((pos > 0) & (pos < 1)).any())
    ref = feats + (vt.ray_embed(direction) + vt.pos_embed(pos)).permute(0, 1, 4, 2, 3)
    torch.testing.assert_close(out, ref, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(normalise_positions(mu, (-20, -20, -2, 20, 20, 2)), pos)


def test_embeddings_change_the_output_and_only_add_to_the_features():
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random', bev_aug=True)
    vt = _small(ray_embedding=dict(), position_embedding=dict()).eval()
    with torch.no_grad():
        out = vt(x, cams(metas)).bev
        ray, pos = vt.ray_embed, vt.pos_embed
        vt.ray_embed = vt.pos_embed = None
        plain = vt(x, cams(metas)).bev
        assert not torch.allclose(out, plain, atol=1e-4)
        # zeroing the last layers makes the embeddings 0: back to the plain output
        for mlp in (ray, pos):
            mlp[2].weight.zero_()
            mlp[2].bias.zero_()
        vt.ray_embed, vt.pos_embed = ray, pos
        torch.testing.assert_close(vt(x, cams(metas)).bev, plain)


def test_bev_convs_run_on_the_render():
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random', bev_aug=True)
    vt = _small(bev_convs=(5, 3, 1)).eval()
    assert [type(m) for m in vt.bev_convs] == [ConvModule, ConvModule, nn.Conv2d]
    with torch.no_grad():
        out = vt(x, cams(metas)).bev
        convs, vt.bev_convs = vt.bev_convs, None
        render = vt(x, cams(metas)).bev
        torch.testing.assert_close(out, convs(render))


def test_gradients_reach_the_embeddings_and_the_bev_convs():
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random', bev_aug=True)
    vt = _small(**OPTS).train()
    (vt(x, cams(metas)).bev * torch.randn(1, 6, 20, 20)).sum().backward()
    for name in ('ray_embed', 'pos_embed', 'bev_convs', 'feat_branch', 'depth_branch',
                 'opacity_branch'):
        for pname, p in getattr(vt, name).named_parameters():
            assert p.grad is not None and bool(p.grad.abs().sum() > 0), f'{name}.{pname}'
    # the position embedding is trained through the predicted depth as well
    rays, _ = small_rays()
    vt = _small(position_embedding=dict()).double()
    logits = torch.randn(1, 2, 64, 4, 8, dtype=torch.float64, requires_grad=True)
    vt.embed(torch.zeros(1, 2, 6, 4, 8, dtype=torch.float64), logits.softmax(2),
             rays).sum().backward()
    assert bool(logits.grad.abs().sum() > 0)


def test_lss_takes_bev_convs_and_rejects_the_embeddings():
    x = torch.randn(1, 2, 8, 4, 8)
    metas = make_metas(1, 2, img_aug='random', bev_aug=True)
    torch.manual_seed(0)
    plain = LSSBaselineTransform(8, 6, bev_scales=(20, ), **SMALL)
    torch.manual_seed(0)
    explicit = LSSBaselineTransform(8, 6, bev_scales=(20, ), bev_convs=None, ray_embedding=None,
                                    position_embedding=None, **SMALL)
    assert plain.bev_convs is None and _trainable(plain) == _trainable(explicit)
    assert torch.equal(plain(x, cams(metas)).bev, explicit(x, cams(metas)).bev)
    lss = LSSBaselineTransform(8, 6, bev_scales=(20, ), bev_convs=(7, 3), **SMALL)
    out = lss(x, cams(metas)).bev
    assert out.shape == (1, 6, 20, 20)
    out.sum().backward()
    assert all(p.grad is not None for p in lss.bev_convs.parameters())
    for name in ('ray_embedding', 'position_embedding'):
        with pytest.raises(ValueError, match=f'LSSBaselineTransform does not support {name}'):
            LSSBaselineTransform(8, 6, bev_scales=(20, ), **SMALL, **{name: dict()})


@pytest.mark.parametrize('kw, match', [
    (dict(bev_convs=(4, )), 'odd ints'),
    (dict(bev_convs=(7, 0)), 'odd ints'),
    (dict(bev_convs=(True, )), 'odd ints'),
    (dict(bev_convs=()), 'non-empty tuple'),
    (dict(bev_convs=7), 'non-empty tuple'),
    (dict(ray_embedding=True), 'must be None or a dict'),
    (dict(ray_embedding=dict(hidden=8)), 'unknown keys'),
    (dict(ray_embedding=dict(position_range=(0, 0, 0, 1, 1, 1))), 'unknown keys'),
    (dict(position_embedding=dict(hidden_channels=0)), 'hidden_channels'),
    (dict(position_embedding=dict(position_range=(-50, -50, 50, 50))), 'position_range'),
    (dict(position_embedding=dict(position_range=(-50, -50, 3, 50, 50, -5))), 'position_range'),
])
def test_bad_option_values_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        _small(**kw)
