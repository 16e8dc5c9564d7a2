"""tools/model_converters/convert_official_checkpoint.py: the authors' vehicle checkpoint onto
the _official config.

The source is built from ``tests/data/official/gaussianlss_effb4_224x480_vehicle_keys.json``
(the names and shapes of the authors' checkpoint, recorded from their modules; no weights),
filled with seeded random values. The conversion is checked for equal outputs: the backbone
against ``efficientnet_pytorch``, the implementation the authors' backbone is; branches,
decoder and heads against torchvision layers assembled in the layout the checkpoint records
(their own modules, outside this repository, agree as well: docs/reproduction.md).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
KEYS = REPO / 'tests' / 'data' / 'official' / 'gaussianlss_effb4_224x480_vehicle_keys.json'
OFFICIAL = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_vehicle_official.py'


def _close(got, expected):
    """Equal up to float rounding: the two sides sum in different orders (and differently per
    CPU ISA), so the bound is relative to the output's scale; a wrong mapping (a missing flip,
    a swapped tensor) is off by the output's own size."""
    scale = float(expected.abs().max()) if expected.numel() else 1.0
    torch.testing.assert_close(got, expected, rtol=1e-3, atol=1e-4 * max(scale, 1e-3))


@pytest.fixture(scope='module')
def conv():
    from tools.model_converters import convert_official_checkpoint
    return convert_official_checkpoint


@pytest.fixture(scope='module')
def official_model(conv):
    return conv.build_model(str(OFFICIAL))


def _authors_checkpoint(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    state = {}
    for name, shape, dtype in json.loads(KEYS.read_text())['tensors']:
        if dtype == 'int64':
            state[name] = torch.randint(0, 1000, shape, dtype=torch.int64, generator=g)
        else:
            state[name] = torch.randn(shape, generator=g)
    state['loss_func.vehicle.loss_fn.weight'] = torch.ones(1)  # the wrapper's loss buffers
    return dict(state_dict=state, hyper_parameters={}, epoch=3)


def test_every_tensor_of_the_authors_checkpoint_lands_in_the_official_model(conv, official_model):
    src = _authors_checkpoint()
    state, info = conv.convert(src, official_model)
    assert info == dict(source_tensors=762, dropped_wrapper_tensors=1)
    official_model.load_state_dict(state, strict=True)  # nothing missing, nothing extra
    theirs = src['state_dict']
    # a block with an expansion conv (block 2 = stage 1, block 0) and one without (block 1)
    assert torch.equal(state['img_backbone.model.blocks.1.0.conv_pw.weight'],
                       theirs['backbone.backbone._blocks.2._expand_conv.weight'])
    assert torch.equal(state['img_backbone.model.blocks.0.1.conv_pw.weight'],
                       theirs['backbone.backbone._blocks.1._project_conv.weight'])
    assert torch.equal(state['img_backbone.model.blocks.4.5.bn3.running_var'],
                       theirs['backbone.backbone._blocks.21._bn2.running_var'])
    assert torch.equal(state['view_transform.depth_branch.2.conv3.bn.weight'],
                       theirs['backbone.neck.prepare_c_layer.depth.4.bn3.weight'])
    assert torch.equal(state['view_transform.opacity_branch.3.bias'],
                       theirs['backbone.neck.prepare_c_layer.opacity.5.bias'])
    assert torch.equal(state['bev_decoder.up2.1.body.2.bn.weight'],
                       theirs['backbone.decoder.up2.conv.3.bn3.weight'])
    assert torch.equal(state['bev_decoder.up3.conv.weight'],
                       theirs['backbone.decoder.up3.1.weight'])
    # the heads run in our row order: 3x3 kernels upside down, the offset's row part negated
    assert torch.equal(state['bev_head.heads.vehicle__seg.0.conv.weight'],
                       theirs['backbone.head.to_logits.vehicle.0.weight'].flip(-2))
    off_w = theirs['backbone.head.to_logits.vehicle_offset.3.weight']
    assert torch.equal(state['bev_head.heads.vehicle__offset.1.weight'][0], off_w[0])
    assert torch.equal(state['bev_head.heads.vehicle__offset.1.weight'][1], -off_w[1])
    assert torch.equal(state['bev_head.heads.vehicle__center.1.bias'],
                       theirs['backbone.head.to_logits.vehicle_center.3.bias'])


def test_a_plain_state_dict_of_their_network_converts_too(conv, official_model):
    src = _authors_checkpoint()['state_dict']
    plain = {k[len('backbone.'):]: v for k, v in src.items() if k.startswith('backbone.')}
    state, info = conv.convert(plain, official_model)
    assert info['source_tensors'] == 762 and len(state) == 762


@pytest.mark.parametrize('change, message', [
    ('extra', "no place in our model for their key 'backbone.neck.extra_conv.weight'"),
    ('shape', "their 'backbone.head.to_logits.vehicle.3.weight' has shape (2, 128, 1, 1)"),
    ('missing', 'tensors of our model get no value from the source'),
])
def test_keys_that_do_not_fit_are_named(conv, official_model, change, message):
    src = _authors_checkpoint()
    state = src['state_dict']
    if change == 'extra':
        state['backbone.neck.extra_conv.weight'] = torch.zeros(3)
    elif change == 'shape':
        state['backbone.head.to_logits.vehicle.3.weight'] = torch.zeros(2, 128, 1, 1)
    else:
        del state['backbone.decoder.enc3.3.conv2.weight']
    with pytest.raises(conv.ConversionError, match=message.replace('(', r'\(').replace(')', r'\)')):
        conv.convert(src, official_model)


def test_their_seven_layer_map_checkpoint_lands_in_the_official_map_config(conv):
    """Their map run has the vehicle network with one tower per map layer (SegHead
    multi_head): the same tensors as the vehicle checkpoint's seg tower, once per layer."""
    layers = ('lane', 'road_segment', 'road_divider', 'lane_divider', 'ped_crossing', 'walkway',
              'carpark_area')
    src = _authors_checkpoint()
    state = src['state_dict']
    tower = {k[len('backbone.head.to_logits.vehicle.'):]: v for k, v in state.items()
             if k.startswith('backbone.head.to_logits.vehicle.')}
    for k in [k for k in state if k.startswith('backbone.head.')]:
        del state[k]
    for i, layer in enumerate(layers):
        for name, value in tower.items():
            state[f'backbone.head.to_logits.{layer}.{name}'] = value + i
    model = conv.build_model(
        str(REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_map_official.py'))
    converted, info = conv.convert(src, model)
    model.load_state_dict(converted, strict=True)
    assert info['source_tensors'] == 762 - 3 * len(tower) + 7 * len(tower)
    assert torch.equal(converted['bev_head.heads.map__walkway.0.conv.weight'],
                       state['backbone.head.to_logits.walkway.0.weight'].flip(-2))
    assert torch.equal(converted['bev_head.heads.map__carpark_area.1.bias'],
                       state['backbone.head.to_logits.carpark_area.3.bias'])


def _authors_pedestrian_checkpoint(seed: int = 0) -> dict:
    """Their pedestrian run (``data=nuscenes_ped``): the vehicle network with the head's
    towers named ``ped``, ``ped_center``, ``ped_offset`` (their SegHead multi_head)."""
    src = _authors_checkpoint(seed)
    src['state_dict'] = {k.replace('head.to_logits.vehicle', 'head.to_logits.ped').replace(
        'loss_func.vehicle', 'loss_func.ped'): v for k, v in src['state_dict'].items()}
    return src


PED_OFFICIAL = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_pedestrian_official.py'


def test_their_pedestrian_checkpoint_lands_in_the_official_pedestrian_config(
        conv, tmp_path, capsys):
    from mmengine.runner import load_checkpoint

    src = _authors_pedestrian_checkpoint()
    theirs = src['state_dict']
    assert any(k.startswith('backbone.head.to_logits.ped_center.') for k in theirs)
    assert not any('vehicle' in k for k in theirs)
    model = conv.build_model(str(PED_OFFICIAL))
    assert set(model.bev_head.heads) == {'pedestrian__seg', 'pedestrian__center',
                                         'pedestrian__offset'}
    state, info = conv.convert(src, model)
    assert info == dict(source_tensors=762, dropped_wrapper_tensors=1)
    model.load_state_dict(state, strict=True)
    assert torch.equal(state['bev_head.heads.pedestrian__seg.0.conv.weight'],
                       theirs['backbone.head.to_logits.ped.0.weight'].flip(-2))
    assert torch.equal(state['bev_head.heads.pedestrian__center.1.bias'],
                       theirs['backbone.head.to_logits.ped_center.3.bias'])
    off = theirs['backbone.head.to_logits.ped_offset.3.weight']
    assert torch.equal(state['bev_head.heads.pedestrian__offset.1.weight'][1], -off[1])
    assert torch.equal(state['view_transform.feat_branch.0.conv.weight'],
                       theirs['backbone.neck.prepare_c_layer.feats.0.weight'])
    # onto the vehicle model the ped towers have no place, and the error says which
    with pytest.raises(conv.ConversionError, match=r"no place .*to_logits\.ped\."):
        conv.convert(src, conv.build_model(str(OFFICIAL)))
    # the command line picks the pedestrian config for it without --config
    path, dst = tmp_path / 'ped.ckpt', tmp_path / 'ped.pth'
    torch.save(src, path)
    assert conv.main([str(path), str(dst)]) == 0
    capsys.readouterr()
    ckpt = load_checkpoint(model, str(dst), map_location='cpu', strict=True)
    assert ckpt['meta']['config'] == str(PED_OFFICIAL)


def test_the_default_config_follows_their_heads_towers(conv):
    assert conv.default_config(_authors_checkpoint()) == OFFICIAL
    assert conv.default_config(_authors_pedestrian_checkpoint()) == PED_OFFICIAL
    src = _authors_checkpoint()
    src['state_dict'] = {k.replace('head.to_logits.vehicle.', 'head.to_logits.walkway.'): v
                         for k, v in src['state_dict'].items()
                         if not k.startswith('backbone.head.to_logits.vehicle_')}
    assert conv.default_config(src) == conv.DEFAULT_MAP_CONFIG
    assert conv.default_config({'pts_bbox_head.x': torch.zeros(1)}) == conv.DEFAULT_DET_CONFIG


def test_the_target_must_decode_in_their_row_order(conv):
    paper = conv.build_model(
        str(REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_vehicle.py'))
    with pytest.raises(conv.ConversionError, match='flip_rows=True'):
        conv.convert(_authors_checkpoint(), paper)


def test_command_line_writes_a_checkpoint_tools_test_can_load(conv, official_model, tmp_path,
                                                              capsys):
    from mmengine.runner import load_checkpoint

    src, dst = tmp_path / 'effb4_224_480_1.ckpt', tmp_path / 'converted.pth'
    torch.save(_authors_checkpoint(seed=1), src)
    assert conv.main([str(src), str(dst), '--config', str(OFFICIAL)]) == 0
    assert '762 tensors' in capsys.readouterr().out
    ckpt = load_checkpoint(official_model, str(dst), map_location='cpu', strict=True)
    assert ckpt['meta']['converted_from'] == str(src)
    bad = tmp_path / 'bad.ckpt'
    torch.save({'state_dict': {'backbone.backbone.nothing.weight': torch.zeros(1)}}, bad)
    assert conv.main([str(bad), str(tmp_path / 'x.pth')]) == 1
    assert "no place in our model for their key 'backbone.backbone.nothing.weight'" in \
        capsys.readouterr().err


def test_converted_backbone_computes_what_efficientnet_pytorch_computes(conv, official_model):
    """The authors' backbone is efficientnet_pytorch's B4 cut after block 21 (static "same"
    padding for 380 x 380, BN eps 1e-3): with the converted weights ours gives its outputs."""
    from efficientnet_pytorch import EfficientNet

    torch.manual_seed(0)
    ref = EfficientNet.from_name('efficientnet-b4')
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():  # BN statistics away from (0, 1) so that they matter
        for m in ref.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    key_map = conv.OfficialKeyMap(official_model)
    theirs = {k: v for k, v in ref.state_dict().items()
              if k.startswith(('_conv_stem.', '_bn0.')) or
              (k.startswith('_blocks.') and int(k.split('.')[1]) < 22)}
    ours = {key_map('backbone.' + k)[len('img_backbone.'):]: v for k, v in theirs.items()}
    backbone = official_model.img_backbone
    backbone.load_state_dict(ours, strict=True)
    ref.eval()
    backbone.eval()
    x = torch.randn(2, 3, 224, 480)
    with torch.no_grad():
        h = ref._swish(ref._bn0(ref._conv_stem(x)))
        ends = []
        for i in range(22):  # the endpoints before each stride-2 block, and the last one
            nxt = ref._blocks[i](h, drop_connect_rate=0.0)
            if nxt.shape[-1] < h.shape[-1]:
                ends.append(h)
            h = nxt
        expected = (ends[2], h)  # stride 8 (56 ch), stride 16 (160 ch)
        got = backbone(x)
    for e, o in zip(expected, got):
        assert e.shape == o.shape
        _close(o, e)


def _reference_network(state: dict) -> dict:
    """The authors' branches, decoder and heads assembled from torchvision layers in the layout
    their checkpoint records (module names = the fixture's keys), loaded with ``state``."""
    from torch import nn
    from torchvision.models.resnet import Bottleneck

    def block(c):  # their BottleneckBlock: a torchvision Bottleneck at constant width
        return Bottleneck(c, c // 4)

    def conv_bn(cin, cout, k, stride=1, bias=False):
        return [nn.Conv2d(cin, cout, k, stride, k // 2, bias=bias), nn.BatchNorm2d(cout),
                nn.ReLU(inplace=True)]

    def branch(cout, bias):
        return nn.Sequential(*conv_bn(216, 256, 3, bias=bias), block(256), block(256),
                             nn.Conv2d(256, cout, 1))

    neck = nn.ModuleDict(dict(feats=branch(128, False), depth=branch(64, True),
                              opacity=branch(1, True)))
    decoder = nn.ModuleDict(dict(
        conv1=nn.Sequential(*conv_bn(128, 128, 7, 2)), enc1=block(128),
        enc2=nn.Sequential(*conv_bn(128, 128, 3, 2), block(128)),
        enc3=nn.Sequential(*conv_bn(128, 256, 3, 2), block(256)),
        up1=nn.ModuleDict(dict(conv=nn.Sequential(*conv_bn(384, 128, 3), block(128)))),
        up2=nn.ModuleDict(dict(conv=nn.Sequential(*conv_bn(256, 128, 3), block(128)))),
        up3=nn.Sequential(nn.Upsample(scale_factor=2, mode='bilinear', align_corners=False),
                          *conv_bn(128, 128, 3))))
    head = nn.ModuleDict({name: nn.Sequential(*conv_bn(128, 128, 3), nn.Conv2d(128, c, 1))
                          for name, c in (('vehicle', 1), ('vehicle_center', 1),
                                          ('vehicle_offset', 2))})
    parts = dict(neck=neck, decoder=decoder, head=head)
    prefixes = dict(neck='backbone.neck.prepare_c_layer.', decoder='backbone.decoder.',
                    head='backbone.head.to_logits.')
    for part, module in parts.items():
        module.load_state_dict({k[len(prefixes[part]):]: v for k, v in state.items()
                                if k.startswith(prefixes[part])}, strict=True)
        module.eval()
    return parts


def _decode(decoder, x):
    up = torch.nn.functional.interpolate
    x1 = decoder.enc1(decoder.conv1(x))
    x2 = decoder.enc2(x1)
    x3 = decoder.enc3(x2)
    y = decoder.up1.conv(torch.cat([x2, up(x3, scale_factor=2, mode='bilinear')], 1))
    y = decoder.up2.conv(torch.cat([x1, up(y, scale_factor=2, mode='bilinear')], 1))
    return decoder.up3(y)


def test_converted_branches_decoder_and_heads_compute_what_their_layout_computes(
        conv, official_model):
    """With converted weights, our branches, decoder (in their row order) and heads (in ours)
    give the outputs of the recorded architecture on the same inputs."""
    src = _authors_checkpoint(seed=4)
    state = src['state_dict']
    g = torch.Generator().manual_seed(5)
    for k, v in state.items():  # valid BN statistics and scales, small weights
        if k.endswith('running_var'):
            state[k] = torch.rand(v.shape, generator=g) + 0.5
        elif v.is_floating_point() and v.dim() == 4:
            state[k] = v * (2.0 / v[0].numel()) ** 0.5
    ref = _reference_network(state)
    converted, _ = conv.convert(src, official_model)
    official_model.load_state_dict(converted, strict=True)
    official_model.eval()
    vt = official_model.view_transform
    x = torch.randn(2, 216, 28, 60, generator=g)
    bev = torch.randn(1, 128, 200, 200, generator=g)
    with torch.no_grad():
        for theirs, ours in (('feats', vt.feat_branch), ('depth', vt.depth_branch),
                             ('opacity', vt.opacity_branch)):
            _close(ours(x), ref['neck'][theirs](x))
        their_dec = _decode(ref['decoder'], bev)  # their row order: front first
        our_dec = official_model.bev_decoder(bev.flip(-2))  # ours: rear first
        _close(our_dec.flip(-2), their_dec)
        for theirs, ours in (('vehicle', 'vehicle__seg'), ('vehicle_center', 'vehicle__center'),
                             ('vehicle_offset', 'vehicle__offset')):
            expected = ref['head'][theirs](their_dec)
            got = official_model.bev_head.heads[ours](our_dec).flip(-2)
            if theirs == 'vehicle_offset':  # (d_col, d_row): rows count the other way
                got = got * torch.tensor([1.0, -1.0]).view(1, 2, 1, 1)
            _close(got, expected)


# -- detection checkpoints (HCIS-Lab/GaussianLSS-3D-Detection, configs/r50_nuimg_704x256.py) ----
DET_KEYS = REPO / 'tests' / 'data' / 'official' / 'gaussianlss_r50_256x704_det_keys.json'
DET_TENSORS = 420  # 318 ResNet-50, 8 FPN, 51 encoder (bins incl.), 40 decoder layer, 3 head
# what configs/detection/gaussianlss_r50_256x704_official_nus.py builds (the same modules)
DET_VIEW_TRANSFORM = dict(
    type='GaussianLSSTransform', in_channels=512, out_channels=256, image_size=(256, 704),
    depth_range=(1.0, 61.0), num_depth_bins=64, error_tolerance=0.5, opacity_threshold=0.01,
    bev_range=(-50., -50., 50., 50.), bev_scales=(200, ), mid_channels=256, num_res_blocks=0,
    branch_conv_bias=(True, True, True), ray_embedding=dict(), position_embedding=dict(),
    bev_convs=(7, 3))
DET_FPN = dict(type='mmdet.FPN', in_channels=[1024, 2048], out_channels=256, num_outs=2)
DET_ALIGN = dict(type='AlignConcatNeck', in_channels=[256, 256], out_channels=512,
                 in_indices=(0, 1), num_convs=0)


def _build_det_model(view_transform=None, neck_list=True):
    """The detection target from dicts. The neck list (FPN, then AlignConcatNeck) runs as an
    ``nn.Sequential`` (``img_neck.0`` = FPN); where the detector does not take a list yet, the
    same Sequential is put in place by hand. ``neck_list=False``: AlignConcatNeck only."""
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules

    register_all_modules()
    import projects.GaussianLSS.gaussianlss  # noqa: F401

    cfg = dict(type='GaussianLSSBEVFormerDet',
               img_backbone=dict(type='mmdet.ResNet', depth=50, num_stages=4,
                                 out_indices=(2, 3), frozen_stages=1, norm_eval=True,
                                 style='pytorch'),
               view_transform=view_transform or DET_VIEW_TRANSFORM,
               bbox_head=dict(type='GaussianLSSSparseQueryHead', num_classes=10,
                              num_query=900, embed_dims=256, num_layers=6))
    if not neck_list:
        return MODELS.build(dict(cfg, img_neck=DET_ALIGN))
    try:
        return MODELS.build(dict(cfg, img_neck=[DET_FPN, DET_ALIGN]))
    except (TypeError, KeyError, AttributeError):  # a list of necks not supported (yet)
        model = MODELS.build(dict(cfg, img_neck=DET_ALIGN))
        model.img_neck = torch.nn.Sequential(MODELS.build(DET_FPN), model.img_neck)
        return model


@pytest.fixture(scope='module')
def det_model():
    return _build_det_model()


def _their_bins():
    """Their encoder's persistent ``bins``: centres of 64 bins of 60/64 m from 1 m."""
    return 1.0 + (torch.arange(64, dtype=torch.float32) + 0.5) * (60.0 / 64)


def _authors_det_checkpoint(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    state = {}
    for name, shape, dtype in json.loads(DET_KEYS.read_text())['tensors']:
        if dtype == 'int64':
            state[name] = torch.randint(0, 1000, shape, dtype=torch.int64, generator=g)
        else:
            state[name] = torch.randn(shape, generator=g)
    state['pts_bbox_head.transformer.encoder.bins'] = _their_bins()
    state['pts_bbox_head.code_weights'] = torch.tensor([2.0, 2.0] + [1.0] * 8)
    return dict(state_dict=state, meta=dict(mmdet_version='2.28.2'))


def test_every_tensor_of_their_detection_checkpoint_lands_in_our_detector(conv, det_model):
    src = _authors_det_checkpoint()
    assert conv.checkpoint_kind(src) == 'detection'
    state, info = conv.convert(src, det_model)
    assert info == dict(
        kind='detection', source_tensors=DET_TENSORS,
        dropped_tensors=['pts_bbox_head.code_weights', 'pts_bbox_head.transformer.encoder.bins'],
        classes=list(conv.MMDET3D_DET_CLASSES),
        permuted_tensors=['pts_bbox_head.label_enc.weight',
                          'pts_bbox_head.transformer.decoder.decoder_layer.cls_branch.6.bias',
                          'pts_bbox_head.transformer.decoder.decoder_layer.cls_branch.6.weight'])
    assert len(state) == DET_TENSORS - 2
    det_model.load_state_dict(state, strict=True)  # nothing missing, nothing extra
    theirs = src['state_dict']
    enc = 'pts_bbox_head.transformer.encoder.'
    layer = 'pts_bbox_head.transformer.decoder.decoder_layer.'
    for ours, their in (
            ('img_backbone.layer3.5.conv2.weight', 'img_backbone.layer3.5.conv2.weight'),
            ('img_backbone.layer1.0.downsample.1.running_var',
             'img_backbone.layer1.0.downsample.1.running_var'),
            ('img_neck.0.lateral_convs.1.conv.weight', 'img_neck.lateral_convs.1.conv.weight'),
            ('img_neck.0.fpn_convs.0.conv.bias', 'img_neck.fpn_convs.0.conv.bias'),
            ('view_transform.feat_branch.0.conv.bias', enc + 'feats.0.bias'),
            ('view_transform.depth_branch.0.bn.running_mean', enc + 'depth.1.running_mean'),
            ('view_transform.opacity_branch.1.weight', enc + 'opacity.3.weight'),
            ('view_transform.ray_embed.2.weight', enc + 'ray_embed.2.weight'),
            ('view_transform.pos_embed.0.bias', enc + 'pos_embed.0.bias'),
            ('view_transform.bev_convs.0.conv.weight', enc + 'gs_render.conv.0.weight'),
            ('view_transform.bev_convs.0.bn.weight', enc + 'gs_render.conv.1.weight'),
            ('view_transform.bev_convs.1.weight', enc + 'gs_render.conv.3.weight'),
            ('bbox_head.layer.self_attn.attention.attn.in_proj_weight',
             layer + 'self_attn.attention.attn.in_proj_weight'),
            ('bbox_head.layer.cross_attn.sampling_offsets.bias',
             layer + 'cross_attn.sampling_offsets.bias'),
            ('bbox_head.layer.ffn.layers.0.0.weight', layer + 'ffn.layers.0.0.weight'),
            ('bbox_head.layer.reg_branch.4.bias', layer + 'reg_branch.4.bias'),
            ('bbox_head.layer.cls_branch.3.weight', layer + 'cls_branch.3.weight'),
            ('bbox_head.init_query_bbox.weight', 'pts_bbox_head.init_query_bbox.weight')):
        assert torch.equal(state[ours], theirs[their]), ours  # unchanged: no flip needed


def test_detection_class_rows_follow_the_target_class_order(conv, det_model):
    """Their classifier rows and label-embedding rows are in their config's class order;
    ours come out in the target's (mmdet3d's by default, or the ``classes`` given), the "no
    object" embedding row last in both."""
    src = _authors_det_checkpoint(seed=2)
    theirs = src['state_dict']
    cls = 'pts_bbox_head.transformer.decoder.decoder_layer.cls_branch.6.'
    ours_of = {'bbox_head.layer.cls_branch.6.weight': cls + 'weight',
               'bbox_head.layer.cls_branch.6.bias': cls + 'bias',
               'bbox_head.label_enc.weight': 'pts_bbox_head.label_enc.weight'}
    their_order = ['car', 'truck', 'construction_vehicle', 'bus', 'trailer', 'barrier',
                   'motorcycle', 'bicycle', 'pedestrian', 'traffic_cone']
    for classes in (None, ['pedestrian', 'car', 'barrier', 'bus', 'truck', 'trailer',
                           'bicycle', 'motorcycle', 'traffic_cone', 'construction_vehicle']):
        state, info = conv.convert(src, det_model, classes)
        names = classes or ['car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle',
                            'motorcycle', 'pedestrian', 'traffic_cone', 'barrier']
        assert info['classes'] == names
        for ours, their in ours_of.items():
            for row, name in enumerate(names):
                assert torch.equal(state[ours][row], theirs[their][their_order.index(name)]), \
                    (ours, name)
        assert torch.equal(state['bbox_head.label_enc.weight'][10],
                           theirs['pts_bbox_head.label_enc.weight'][10])
    with pytest.raises(conv.ConversionError, match=re.escape("unknown: ['van']")):
        conv.convert(src, det_model, ['van'] + names[1:])
    with pytest.raises(conv.ConversionError, match='num_classes=10'):
        conv.convert(src, det_model, names[:9])
    with pytest.raises(conv.ConversionError, match='distinct'):
        conv.convert(src, det_model, ['car'] + names[:9])


def test_detection_config_classes_are_read_from_the_config(conv):
    official = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_official_nus.py'
    assert conv.config_classes(str(official)) == list(conv.MMDET3D_DET_CLASSES)


def test_their_detection_state_dict_without_the_mmcv_wrapper_converts_too(conv, det_model):
    state, info = conv.convert(_authors_det_checkpoint()['state_dict'], det_model)
    assert info['source_tensors'] == DET_TENSORS and len(state) == DET_TENSORS - 2


@pytest.mark.parametrize('change, message', [
    ('extra', "no place in our model for their key "
              "'pts_bbox_head.transformer.encoder.extra.weight'"),
    ('shape', "their 'pts_bbox_head.label_enc.weight' has shape (21, 255), our "
              "'bbox_head.label_enc.weight' (11, 255)"),
    ('missing', "tensors of our model get no value from the source, e.g. "
                "['view_transform.ray_embed.0.weight']"),
    ('bins', "differ from the target view_transform's"),
])
def test_detection_keys_that_do_not_fit_are_named(conv, det_model, change, message):
    src = _authors_det_checkpoint()
    state = src['state_dict']
    if change == 'extra':
        state['pts_bbox_head.transformer.encoder.extra.weight'] = torch.zeros(3)
    elif change == 'shape':  # a 20-class head
        state['pts_bbox_head.label_enc.weight'] = torch.zeros(21, 255)
    elif change == 'missing':
        del state['pts_bbox_head.transformer.encoder.ray_embed.0.weight']
    else:  # bin centres of another depth range
        state['pts_bbox_head.transformer.encoder.bins'] = _their_bins() + 1.0
    with pytest.raises(conv.ConversionError, match=re.escape(message)):
        conv.convert(src, det_model)


def test_detection_target_must_have_their_fpn_and_encoder_modules(conv):
    with pytest.raises(conv.ConversionError, match='no FPN in its img_neck'):
        conv.convert(_authors_det_checkpoint(), _build_det_model(neck_list=False))
    vt = dict(DET_VIEW_TRANSFORM, ray_embedding=None)  # our default: no ray embedding
    with pytest.raises(conv.ConversionError, match=re.escape(
            "their key 'pts_bbox_head.transformer.encoder.ray_embed.0.weight' maps to "
            "'view_transform.ray_embed.0.weight', which our model does not have")):
        conv.convert(_authors_det_checkpoint(), _build_det_model(vt))
    vt = dict(DET_VIEW_TRANSFORM, num_res_blocks=2)  # the segmentation branches' bottlenecks
    with pytest.raises(conv.ConversionError, match='get no value from the source'):
        conv.convert(_authors_det_checkpoint(), _build_det_model(vt))


def test_detection_command_line_picks_the_detection_config(conv, det_model, official_model,
                                                           tmp_path, capsys, monkeypatch):
    from mmengine.runner import load_checkpoint

    cfg = tmp_path / 'det_official.py'  # stands in for the detection config (default path)
    cfg.write_text('# built by the test\n')
    monkeypatch.setattr(conv, 'DEFAULT_DET_CONFIG', cfg)
    built = []
    monkeypatch.setattr(conv, 'build_model', lambda c: built.append(c) or det_model)
    src, dst = tmp_path / 'gaussianlss_r50.pth', tmp_path / 'converted.pth'
    torch.save(_authors_det_checkpoint(seed=1), src)
    assert conv.main([str(src), str(dst)]) == 0
    assert built == [str(cfg)]
    out = capsys.readouterr().out
    assert f'{DET_TENSORS - 2} tensors from {DET_TENSORS}' in out and 'detection' in out
    ckpt = load_checkpoint(det_model, str(dst), map_location='cpu', strict=True)
    assert ckpt['meta']['kind'] == 'detection'
    monkeypatch.setattr(conv, 'build_model', lambda c: official_model)
    assert conv.main([str(src), str(dst), '--config', str(OFFICIAL)]) == 1  # a segmentor
    assert 'needs a GaussianLSSBEVFormerDet' in capsys.readouterr().err


def test_converted_encoder_parts_compute_what_their_layout_computes(conv, det_model):
    """Branches, ray / position embeddings and the post-render convs, with converted weights,
    give the outputs of torch layers assembled in the layout their checkpoint records."""
    from torch import nn

    src = _authors_det_checkpoint(seed=3)
    state = src['state_dict']
    g = torch.Generator().manual_seed(4)
    for k, v in state.items():  # valid BN statistics, small weights
        if k.endswith('running_var'):
            state[k] = torch.rand(v.shape, generator=g) + 0.5
        elif v.is_floating_point() and v.dim() in (2, 4) and 'init_query' not in k:
            state[k] = v * (2.0 / v[0].numel()) ** 0.5

    def branch(cout):
        return nn.Sequential(nn.Conv2d(512, 256, 3, padding=1), nn.BatchNorm2d(256), nn.ReLU(),
                             nn.Conv2d(256, cout, 1))

    def mlp():
        return nn.Sequential(nn.Linear(3, 128), nn.ReLU(), nn.Linear(128, 256))

    ref = nn.ModuleDict(dict(
        feats=branch(256), depth=branch(64), opacity=branch(1), ray_embed=mlp(),
        pos_embed=mlp(), gs_render=nn.ModuleDict(dict(conv=nn.Sequential(
            nn.Conv2d(256, 256, 7, padding=3, bias=False), nn.BatchNorm2d(256), nn.ReLU(),
            nn.Conv2d(256, 256, 3, padding=1, bias=False))))))
    enc = 'pts_bbox_head.transformer.encoder.'
    ref.load_state_dict({k[len(enc):]: v for k, v in state.items()
                         if k.startswith(enc) and k != enc + 'bins'}, strict=True)
    ref.eval()
    converted, _ = conv.convert(src, det_model)
    det_model.load_state_dict(converted, strict=True)
    det_model.eval()
    vt = det_model.view_transform
    x = torch.randn(2, 512, 16, 44, generator=g)
    v = torch.randn(2, 50, 3, generator=g)
    bev = torch.randn(1, 256, 40, 40, generator=g)  # any size: stride-1 convs
    with torch.no_grad():
        for theirs, ours in (('feats', vt.feat_branch), ('depth', vt.depth_branch),
                             ('opacity', vt.opacity_branch)):
            _close(ours(x), ref[theirs](x))
        _close(vt.ray_embed(v), ref['ray_embed'](v))
        _close(vt.pos_embed(v), ref['pos_embed'](v))
        # same BEV layout (rows along y, columns along x): the kernels as they are
        _close(vt.post_render(bev), ref['gs_render']['conv'](bev))
    assert torch.allclose(vt.depth_bins.float(), _their_bins(), atol=1e-5)


def _their_decoder_layer(state: dict):
    """Their shared decoder layer assembled from torch layers under the names the checkpoint
    records (``...decoder.decoder_layer.*``), loaded with ``state``, and its forward: position
    MLP, self-attention with the mask -tau_h(f_i) ||c_i - c_j||, deformable attention on the BEV
    (mmcv's pytorch kernel, what their module runs off the GPU), FFN, branches, refinement."""
    from mmcv.ops.multi_scale_deform_attn import multi_scale_deformable_attn_pytorch
    from torch import nn

    d = 256
    m = nn.Module()
    m.position_encoder = nn.Sequential(nn.Linear(3, d), nn.LayerNorm(d), nn.ReLU(),
                                       nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU())
    m.self_attn = nn.Module()
    m.self_attn.attention = nn.Module()
    m.self_attn.attention.attn = nn.MultiheadAttention(d, 8, batch_first=True)
    m.self_attn.gen_tau = nn.Linear(d, 8)
    m.cross_attn = nn.Module()
    m.cross_attn.sampling_offsets = nn.Linear(d, 8 * 4 * 2)
    m.cross_attn.attention_weights = nn.Linear(d, 8 * 4)
    m.cross_attn.value_proj = nn.Linear(d, d)
    m.cross_attn.output_proj = nn.Linear(d, d)
    m.ffn = nn.Module()
    m.ffn.layers = nn.Sequential(nn.Sequential(nn.Linear(d, 512), nn.ReLU()), nn.Linear(512, d))
    m.norm1, m.norm2, m.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
    m.cls_branch = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, d),
                                 nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, 10))
    m.reg_branch = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU(),
                                 nn.Linear(d, 10))
    prefix = 'pts_bbox_head.transformer.decoder.decoder_layer.'
    m.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)},
                      strict=True)
    m.eval()

    def forward(box, feat, bev, h, w):
        b, q, _ = box.shape
        f = feat + m.position_encoder(box[..., :3])
        c = box[..., :2] * 100.0 - 50.0  # decode_bbox with pc_range +-50 m
        dist = -(c[:, :, None] - c[:, None]).norm(dim=-1)  # (B, Q, Q)
        tau = m.self_attn.gen_tau(f).permute(0, 2, 1)  # (B, 8, Q)
        mask = (dist[:, None] * tau[..., None]).flatten(0, 1)
        f = m.norm1(f + m.self_attn.attention.attn(f, f, f, attn_mask=mask)[0])
        ca = m.cross_attn
        value = ca.value_proj(bev).view(b, h * w, 8, d // 8)
        offsets = ca.sampling_offsets(f).view(b, q, 8, 1, 4, 2)
        weights = ca.attention_weights(f).view(b, q, 8, 4).softmax(-1).view(b, q, 8, 1, 4)
        loc = box[:, :, None, None, None, :2] + offsets / torch.tensor([w, h], dtype=f.dtype)
        out = multi_scale_deformable_attn_pytorch(value, torch.tensor([[h, w]]), loc, weights)
        f = m.norm2(f + ca.output_proj(out))
        f = m.norm3(f + m.ffn.layers(f))
        delta = m.reg_branch(f)
        xyz = (delta[..., :3] + torch.logit(box[..., :3].clamp(1e-5, 1 - 1e-5))).sigmoid()
        return f, m.cls_branch(f), torch.cat([xyz, delta[..., 3:]], dim=-1)

    return forward


def test_converted_decoder_layer_computes_what_their_layer_computes(conv, det_model):
    """One refinement step of our shared layer, with converted weights, gives the outputs of
    their layer (assembled from torch layers in the recorded layout) on the same queries and
    the same 200 x 200 BEV: no transform of the sampling offsets or reference points."""
    src = _authors_det_checkpoint(seed=6)
    state = src['state_dict']
    g = torch.Generator().manual_seed(7)
    for k, v in state.items():
        if v.is_floating_point() and v.dim() == 2 and 'decoder_layer' in k:
            state[k] = v * (1.0 / v.shape[1]) ** 0.5
    # their class order kept (identity permutation): the logits compare column by column
    converted, _ = conv.convert(src, det_model, conv.THEIR_DET_CLASSES)
    det_model.load_state_dict(converted, strict=True)
    det_model.eval()
    theirs = _their_decoder_layer(state)
    b, q, h, w = 2, 30, 200, 200
    box = torch.randn(b, q, 10, generator=g)
    box[..., :3] = torch.rand(b, q, 3, generator=g) * 0.9 + 0.05
    feat = torch.randn(b, q, 256, generator=g)
    bev = torch.randn(b, h * w, 256, generator=g)
    with torch.no_grad():
        expected = theirs(box, feat, bev, h, w)
        got = det_model.bbox_head.layer(box, feat, bev, torch.tensor([[h, w]]),
                                        torch.tensor([0]), None)
    for e, o in zip(expected, got):
        _close(o, e)
