"""``conv_init='pytorch'``: the ``_official`` configs start every convolution of the branches,
bottlenecks, decoder and heads at PyTorch's default initialisation, as the authors' plain torch
layers, instead of mmcv ConvModule's Kaiming fan-out (2.25x / 2.45x the weight std)."""
from __future__ import annotations

import copy
import math
from pathlib import Path

import pytest
import torch
from mmengine.config import Config
from torch import nn

REPO = Path(__file__).resolve().parents[2]
GLSS = REPO / 'configs' / 'gaussianlss'
PARTS = ('view_transform', 'bev_decoder', 'bev_head')


def _initialised(name: str):
    from mmdet3d.registry import MODELS

    cfg = copy.deepcopy(Config.fromfile(str(GLSS / name)).model)
    cfg.img_backbone.pretrained = False  # nothing to download; the backbone is not measured
    torch.manual_seed(0)
    model = MODELS.build(cfg)
    model.init_weights()
    return model


@pytest.fixture(scope='module')
def official():
    return _initialised('gaussianlss_effb4_224x480_vehicle_official.py')


@pytest.fixture(scope='module')
def paper():
    return _initialised('gaussianlss_effb4_224x480_vehicle.py')


def _convs(model):
    for part in PARTS:
        for name, m in getattr(model, part).named_modules():
            if isinstance(m, nn.modules.conv._ConvNd):
                yield f'{part}.{name}', m


def _fan_in(conv) -> int:
    return conv.weight[0].numel()


def _fan_out(conv) -> int:
    return conv.weight.shape[0] * conv.weight[0, 0].numel()


def test_official_convs_have_pytorch_default_weights_after_init_weights(official):
    """PyTorch's default is uniform in +-1/sqrt(fan_in) (std 1/sqrt(3 fan_in)) for weights and
    biases; Kaiming fan-out normal would have std sqrt(2/fan_out) and exceed the bound."""
    convs = list(_convs(official))
    assert len(convs) >= 40
    for name, conv in convs:
        bound = 1 / math.sqrt(_fan_in(conv))
        w = conv.weight.detach()
        assert w.abs().max() <= bound * (1 + 1e-6), name
        assert w.abs().max() > 0.9 * bound, name  # filled, not shrunk
        if w.numel() >= 4096:
            assert w.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.05), name
        if conv.bias is not None:  # PyTorch draws biases too (mmcv sets them to 0)
            b = conv.bias.detach()
            assert b.abs().max() <= bound * (1 + 1e-6) and b.abs().max() > 0, name
    for part in PARTS:
        for name, m in getattr(official, part).named_modules():
            if isinstance(m, nn.BatchNorm2d):
                assert torch.all(m.weight == 1) and torch.all(m.bias == 0), (part, name)


def _std(model, path: str) -> float:
    return model.get_submodule(path).weight.detach().std().item()


@pytest.mark.parametrize('path, ratio', [
    ('view_transform.feat_branch.0.conv', 2.25),  # 3x3 216 -> 256: sqrt(6 * 216 / 256)
    ('view_transform.depth_branch.0.conv', 2.25),
    ('view_transform.feat_branch.1.conv2.conv', math.sqrt(6)),  # bottleneck 3x3 64 -> 64
    ('bev_decoder.up1.0.conv', math.sqrt(6 * 384 / 128)),  # 3x3 384 -> 128
    ('bev_decoder.enc2.0.conv', math.sqrt(6)),  # 3x3 128 -> 128
    ('bev_head.heads.vehicle__seg.0.conv', math.sqrt(6)),  # head 3x3 128 -> 128
])
def test_kaiming_fan_out_vs_pytorch_default_std_ratio(paper, official, path, ratio):
    """The std ratio the issue measured: mmcv's Kaiming fan-out (the paper-default config) over
    PyTorch's default (the ``_official`` one), sqrt(2 / fan_out) * sqrt(3 fan_in)."""
    conv = official.get_submodule(path)
    assert ratio == pytest.approx(math.sqrt(6 * _fan_in(conv) / _fan_out(conv)), rel=1e-9)
    assert _std(paper, path) / _std(official, path) == pytest.approx(ratio, rel=0.06)
    assert _std(paper, path) == pytest.approx(math.sqrt(2 / _fan_out(conv)), rel=0.05)


def test_official_map_and_detection_configs_take_pytorch_init():
    for name in ('gaussianlss/gaussianlss_effb4_224x480_map_official.py',
                 'gaussianlss/gaussianlss_effb4_224x480_vehicle_vis_official.py'):
        m = Config.fromfile(str(REPO / 'configs' / name)).model
        assert (m.view_transform.conv_init, m.bev_decoder.conv_init,
                m.bev_head.conv_init) == ('pytorch', ) * 3, name
    det = Config.fromfile(str(REPO / 'configs/detection/gaussianlss_r50_256x704_official_nus.py'))
    assert det.model.view_transform.conv_init == 'pytorch'
    paper = Config.fromfile(str(GLSS / 'gaussianlss_effb4_224x480_vehicle.py')).model
    assert all(paper[p].get('conv_init', 'mmcv') == 'mmcv' for p in PARTS)


def test_seg_prior_is_set_after_the_reset_and_bad_values_are_refused():
    from projects.GaussianLSS.gaussianlss.bev_decoders import GaussianLSSUNetDecoder
    from projects.GaussianLSS.gaussianlss.heads import GaussianLSSBEVSegHead
    from projects.GaussianLSS.gaussianlss.view_transforms import GaussianLSSTransform

    head = GaussianLSSBEVSegHead(16, seg_prior=0.01, conv_init='pytorch')
    head.init_weights()
    assert torch.allclose(head.heads['vehicle__seg'][-1].bias,
                          torch.tensor(-math.log(99.0)))
    assert head.heads['vehicle__seg'][0].conv.weight.abs().max() <= 1 / math.sqrt(16 * 9)
    for build in (lambda **k: GaussianLSSBEVSegHead(16, **k),
                  lambda **k: GaussianLSSUNetDecoder(16, (16, 16, 16), 16, **k),
                  lambda **k: GaussianLSSTransform(8, 4, image_size=(32, 64), mid_channels=8,
                                                   num_res_blocks=1, bev_scales=(20, ), **k)):
        with pytest.raises(ValueError, match="conv_init must be one of"):
            build(conv_init='kaiming')
        with pytest.raises(ValueError, match="would undo init_cfg"):
            build(conv_init='pytorch', init_cfg=dict(type='Kaiming', layer='Conv2d'))
