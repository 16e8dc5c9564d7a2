"""Convert a checkpoint of the authors' code (GaussianLSS segmentation or 3D detection) to ours.

    python tools/model_converters/convert_official_checkpoint.py SRC DST \
        [--config configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_official.py]

``SRC`` is one of their Lightning checkpoints (``effb4_224_480_1.ckpt``: a dict with
``state_dict`` whose network keys start with ``backbone.``) or a plain state dict of their
``GaussianLSS`` network. ``DST`` is an mmengine checkpoint for ``tools/test.py CONFIG DST``
with ``CONFIG`` the ``--config`` given here: an ``_official`` config (one 200x200 render,
``bev_decoder.flip_rows=True``). Without ``--config`` it is chosen by their head's towers:
the vehicle one (``vehicle*``), ``gaussianlss_effb4_224x480_pedestrian_official.py`` for
their pedestrian run (``ped``, ``ped_center``, ``ped_offset``: ``data=nuscenes_ped``), and
``gaussianlss_effb4_224x480_map_official.py`` for their map run (one tower per map layer).

Every tensor is mapped by name, exactly (no resampling, no approximation):

============================================  ==============================================
theirs                                        ours
============================================  ==============================================
``backbone._conv_stem`` / ``_bn0``            ``img_backbone.model.conv_stem`` / ``bn1``
``backbone._blocks.N.<layer>``                ``img_backbone.model.blocks.S.I.<layer>`` (N-th
                                              block = block I of stage S; layer names below)
``neck.prepare_c_layer.{feats,depth,          ``view_transform.{feat,depth,opacity}_branch``:
opacity}.{0,1,3..,last}``                     ``0.conv``, ``0.bn``, bottlenecks, 1x1
``decoder.{conv1,enc*,up*}``                  ``bev_decoder.{stem,enc*,up*}``
``head.to_logits.<g>[_center|_offset]``       ``bev_head.heads.<group>__{seg,center,offset}``
``head.to_logits.<map layer>``                ``bev_head.heads.map__<map layer>``
============================================  ==============================================

Their BEV map has the front at row 0, ours the rear. The decoder runs in their row order
(``flip_rows``) and so takes their weights as they are; the heads run in ours, so their 3x3
kernels are flipped upside down and the row component (channel 1) of the offset output is
negated. Both are exact: a zero-padded stride-1 convolution commutes with the flip.

Keys of their training wrapper that are not network weights (``loss_func.*``, ``metrics.*``)
are dropped and counted; any other key that has no place in our model, a tensor whose shape
differs, or a parameter of ours that nothing fills stops the conversion with an error that
names it.

Detection checkpoints (HCIS-Lab/GaussianLSS-3D-Detection, their mmdet3d 1.0rc6 detector of
``configs/r50_nuimg_704x256.py``: keys ``img_backbone.``, ``img_neck.``, ``pts_bbox_head.``)
are recognised by their keys and go onto ``GaussianLSSBEVFormerDet`` (``--config`` default
``configs/detection/gaussianlss_r50_256x704_official_nus.py``), every tensor by name and
unchanged:

=====================================================  =========================================
theirs                                                 ours
=====================================================  =========================================
``img_backbone.*`` (mmdet ResNet-50)                   ``img_backbone.*``
``img_neck.{lateral,fpn}_convs.*`` (FPN)               ``img_neck.0.*`` (first neck of the list)
``pts_bbox_head.transformer.encoder.``                 ``view_transform.``
``{feats,depth,opacity}.{0,1,3}``                      ``{feat,depth,opacity}_branch.``
                                                       ``{0.conv,0.bn,1}``
``...encoder.{ray_embed,pos_embed}.{0,2}``             ``view_transform.{ray_embed,pos_embed}.*``
``...encoder.gs_render.conv.{0,1,3}``                  ``view_transform.bev_convs.{0.conv,0.bn,1}``
``pts_bbox_head.transformer.decoder.decoder_layer.*``  ``bbox_head.layer.*``
``pts_bbox_head.{init_query_bbox,label_enc}``          ``bbox_head.*``
=====================================================  =========================================

Their class order (car, truck, construction_vehicle, bus, trailer, barrier, motorcycle,
bicycle, pedestrian, traffic_cone) is not mmdet3d's (car, truck, trailer, bus,
construction_vehicle, bicycle, motorcycle, pedestrian, traffic_cone, barrier): the rows of the
classifier's last layer (``decoder_layer.cls_branch.<last>``) and the class rows of
``label_enc`` (its last row, "no object", stays last) are permuted into the order of the
target config's ``class_names``; a class of ours that they do not have is an error.
Their ``pts_bbox_head.code_weights`` (frozen) are dropped; their ``encoder.bins`` (depth-bin
centres) are checked against the target's and dropped. Their BEV has rows along y and columns
along x of the LiDAR frame, as ours, so nothing is flipped (docs/reproduction.md, "Official
checkpoints", also for what a converted detector does not reproduce bit for bit).
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Sequence

import torch


REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_vehicle_official.py'
DEFAULT_PED_CONFIG = \
    REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_pedestrian_official.py'
DEFAULT_MAP_CONFIG = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_map_official.py'
DEFAULT_DET_CONFIG = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_official_nus.py'
# their map run's layers (config/data/nuscenes_map.yaml), one head tower each
_MAP_LAYERS = ('lane', 'road_segment', 'road_divider', 'lane_divider', 'ped_crossing',
               'walkway', 'carpark_area')

# efficientnet_pytorch block layers -> timm's, for blocks without / with an expansion conv
_DS_LAYERS = {'_depthwise_conv': 'conv_dw', '_bn1': 'bn1', '_se_reduce': 'se.conv_reduce',
              '_se_expand': 'se.conv_expand', '_project_conv': 'conv_pw', '_bn2': 'bn2'}
_IR_LAYERS = {'_expand_conv': 'conv_pw', '_bn0': 'bn1', '_depthwise_conv': 'conv_dw',
              '_bn1': 'bn2', '_se_reduce': 'se.conv_reduce', '_se_expand': 'se.conv_expand',
              '_project_conv': 'conv_pwl', '_bn2': 'bn3'}
_BRANCHES = {'feats': 'feat_branch', 'depth': 'depth_branch', 'opacity': 'opacity_branch'}
# their output names per class group (config/data/nuscenes_{vehicle,ped}.yaml) -> ours
_GROUP_NAMES = {'vehicle': 'vehicle', 'ped': 'pedestrian'}
_WRAPPER_PREFIXES = ('loss_func.', 'metrics.')
_DET_PREFIXES = ('img_backbone.', 'img_neck.', 'pts_bbox_head.')


class ConversionError(ValueError):
    """The source does not fit the target model; the message names the keys."""


def _bottleneck(rest: str) -> str:
    """torchvision ``Bottleneck`` ``conv{k}``/``bn{k}`` -> our ``ResBottleneck`` ``body.{k-1}``."""
    m = re.fullmatch(r'(conv|bn)([123])\.(.+)', rest)
    if not m:
        raise KeyError(rest)
    return f'body.{int(m[2]) - 1}.{"conv" if m[1] == "conv" else "bn"}.{m[3]}'


def _branch_bottleneck(rest: str) -> str:
    """torchvision ``Bottleneck`` -> the branch bottleneck of ``make_branch`` (``conv{k}.conv``)."""
    m = re.fullmatch(r'(conv|bn)([123])\.(.+)', rest)
    if not m:
        raise KeyError(rest)
    return f'conv{m[2]}.{"conv" if m[1] == "conv" else "bn"}.{m[3]}'


class OfficialKeyMap:
    """Maps the authors' network keys onto our segmentor's, for one built model of ours."""

    def __init__(self, model: torch.nn.Module) -> None:
        backbone = model.img_backbone.model
        self.block_index: list[tuple[int, int, bool]] = []  # N -> (stage, index, has expand)
        for s, stage in enumerate(backbone.blocks):
            for i, block in enumerate(stage):
                self.block_index.append((s, i, hasattr(block, 'conv_pwl')))
        self.num_res_blocks = len(model.view_transform.feat_branch) - 2
        self.head_towers = set(model.bev_head.heads.keys())

    def __call__(self, key: str) -> str:
        """Our name of their ``key`` (without the Lightning ``backbone.`` prefix)."""
        part, _, rest = key.partition('.')
        try:
            return getattr(self, f'_{part}')(rest)
        except (AttributeError, KeyError, IndexError, TypeError, ValueError):
            raise ConversionError(f'no place in our model for their key {key!r}') from None

    def _backbone(self, rest: str) -> str:
        if rest.startswith('_conv_stem.'):
            return 'img_backbone.model.conv_stem.' + rest[len('_conv_stem.'):]
        if rest.startswith('_bn0.'):
            return 'img_backbone.model.bn1.' + rest[len('_bn0.'):]
        m = re.fullmatch(r'_blocks\.(\d+)\.(_\w+?)\.(.+)', rest)
        stage, index, expands = self.block_index[int(m[1])]
        layer = (_IR_LAYERS if expands else _DS_LAYERS)[m[2]]
        return f'img_backbone.model.blocks.{stage}.{index}.{layer}.{m[3]}'

    def _neck(self, rest: str) -> str:
        m = re.fullmatch(r'prepare_c_layer\.(feats|depth|opacity)\.(\d+)\.(.+)', rest)
        branch, idx, tail = _BRANCHES[m[1]], int(m[2]), m[3]
        n = self.num_res_blocks
        if idx == 0:  # Conv3x3
            return f'view_transform.{branch}.0.conv.{tail}'
        if idx == 1:  # BN (2 is the ReLU)
            return f'view_transform.{branch}.0.bn.{tail}'
        if 3 <= idx < 3 + n:
            return f'view_transform.{branch}.{idx - 2}.{_branch_bottleneck(tail)}'
        if idx == 3 + n:  # the 1x1 output conv
            return f'view_transform.{branch}.{n + 1}.{tail}'
        raise KeyError(rest)

    def _decoder(self, rest: str) -> str:
        name, _, tail = rest.partition('.')
        conv_bn = {'0': 'conv', '1': 'bn'}
        if name == 'conv1':  # 7x7 stride-2 stem: Sequential(conv, bn, relu)
            i, _, t = tail.partition('.')
            return f'bev_decoder.stem.{conv_bn[i]}.{t}'
        if name == 'enc1':  # a bare Bottleneck
            return f'bev_decoder.enc1.0.{_bottleneck(tail)}'
        if name in ('enc2', 'enc3'):  # Sequential(conv, bn, relu, Bottleneck)
            i, _, t = tail.partition('.')
            if i == '3':
                return f'bev_decoder.{name}.1.{_bottleneck(t)}'
            return f'bev_decoder.{name}.0.{conv_bn[i]}.{t}'
        if name in ('up1', 'up2'):  # Up: .conv = Sequential(conv, bn, relu, Bottleneck)
            conv, _, t = tail.partition('.')
            i, _, t = t.partition('.')
            if conv != 'conv':
                raise KeyError(rest)
            if i == '3':
                return f'bev_decoder.{name}.1.{_bottleneck(t)}'
            return f'bev_decoder.{name}.0.{conv_bn[i]}.{t}'
        if name == 'up3':  # Sequential(upsample, conv, bn, relu)
            i, _, t = tail.partition('.')
            return f'bev_decoder.up3.{ {"1": "conv", "2": "bn"}[i]}.{t}'
        raise KeyError(rest)

    def _head(self, rest: str) -> str:
        m = re.fullmatch(r'to_logits\.(\w+)\.([013])\.(.+)', rest)
        output, layer, tail = m[1], {'0': '0.conv', '1': '0.bn', '3': '1'}[m[2]], m[3]
        if f'map__{output}' in self.head_towers:  # a map layer with its own tower
            return f'bev_head.heads.map__{output}.{layer}.{tail}'
        g = re.fullmatch(r'(\w+?)(_center|_offset)?', output)
        kind = {None: 'seg', '_center': 'center', '_offset': 'offset'}[g[2]]
        tower = f'{_GROUP_NAMES[g[1]]}__{kind}'
        if tower not in self.head_towers:
            raise KeyError(tower)
        return f'bev_head.heads.{tower}.{layer}.{tail}'


def network_state(src: dict) -> tuple[dict[str, tuple[str, torch.Tensor]], int]:
    """Their network's tensors from a Lightning checkpoint or a plain state dict, as
    ``{network key: (key in the file, tensor)}``, and the number of wrapper tensors (losses,
    metrics) left out."""
    state = src.get('state_dict', src) if isinstance(src, dict) else None
    if not isinstance(state, dict) or not state or not all(
            isinstance(v, torch.Tensor) for v in state.values()):
        raise ConversionError('the source holds no state dict of tensors (expected a Lightning '
                              "checkpoint with 'state_dict' or a plain state dict)")
    dropped = [k for k in state if k.startswith(_WRAPPER_PREFIXES)]
    state = {k: v for k, v in state.items() if k not in dropped}
    # ModelModule keeps the network as .backbone, whose own backbone is .backbone again
    if any(k.startswith('backbone.backbone.') for k in state):
        outside = [k for k in state if not k.startswith('backbone.')]
        if outside:
            raise ConversionError(f'unexpected keys outside the network: {outside[:5]}')
        return {k[len('backbone.'):]: (k, v) for k, v in state.items()}, len(dropped)
    return {k: (k, v) for k, v in state.items()}, len(dropped)


def checkpoint_kind(src: dict) -> str:
    """``'detection'`` for a checkpoint of their mmdet3d detector (keys ``img_backbone.``,
    ``img_neck.``, ``pts_bbox_head.``), else ``'segmentation'``."""
    state = src.get('state_dict', src) if isinstance(src, dict) else None
    if isinstance(state, dict) and any(isinstance(k, str) and k.startswith(_DET_PREFIXES)
                                       for k in state):
        return 'detection'
    return 'segmentation'


def default_config(src: dict) -> Path:
    """The ``_official`` config a checkpoint of theirs goes onto when ``--config`` is not given:
    the detection config for their detector, else by their head's towers: the pedestrian config
    for ``to_logits.ped*`` (``data=nuscenes_ped``), the map config for the map layers, the
    vehicle config otherwise."""
    if checkpoint_kind(src) == 'detection':
        return DEFAULT_DET_CONFIG
    try:
        state, _ = network_state(src)
    except ConversionError:
        return DEFAULT_CONFIG
    towers = {m[1] for k in state if (m := re.match(r'head\.to_logits\.(\w+?)\.', k))}
    if towers & set(_MAP_LAYERS):
        return DEFAULT_MAP_CONFIG
    if towers and all(t in ('ped', 'ped_center', 'ped_offset') for t in towers):
        return DEFAULT_PED_CONFIG
    return DEFAULT_CONFIG


def _check_target(key: str, ours: str, value: torch.Tensor, own: dict, out: dict) -> None:
    """Their ``key`` mapped to ``ours`` must name a tensor of our model of the same shape that
    no other key filled."""
    if ours not in own:
        raise ConversionError(f'their key {key!r} maps to {ours!r}, which our model does not '
                              f'have')
    if ours in out:
        raise ConversionError(f'their keys map twice onto {ours!r} (second: {key!r})')
    if tuple(value.shape) != tuple(own[ours].shape):
        raise ConversionError(f'their {key!r} has shape {tuple(value.shape)}, our {ours!r} '
                              f'{tuple(own[ours].shape)}')


def convert(src: dict, model: torch.nn.Module, classes: Sequence[str] | None = None
            ) -> tuple[dict[str, torch.Tensor], dict]:
    """Our state dict for ``model`` from their checkpoint ``src``: a segmentation checkpoint
    onto a built segmentor of an ``_official`` config, a detection checkpoint
    (:func:`checkpoint_kind`) onto a ``GaussianLSSBEVFormerDet`` (:func:`convert_detection`,
    ``classes``: the target's class order); raises :class:`ConversionError` naming any key
    that does not fit."""
    if checkpoint_kind(src) == 'detection':
        return convert_detection(src, model, classes)
    if not hasattr(model, 'bev_decoder'):
        raise ConversionError('a segmentation checkpoint needs a segmentor of an _official '
                              'segmentation config (the target model has no bev_decoder)')
    decoder = model.bev_decoder
    if not getattr(decoder, 'flip_rows', False):
        raise ConversionError('the target config must set model.bev_decoder.flip_rows=True: '
                              "their decoder's stride-2 convolutions learned their BEV row "
                              'order (front first); use an _official config')
    state, dropped = network_state(src)
    key_map = OfficialKeyMap(model)
    own = model.state_dict()
    out: dict[str, torch.Tensor] = {}
    for net_key, (key, value) in state.items():
        try:
            ours = key_map(net_key)
        except ConversionError:
            raise ConversionError(f'no place in our model for their key {key!r}') from None
        _check_target(key, ours, value, own, out)
        if ours.startswith('bev_head.heads.'):
            value = _to_our_row_order(ours, value)
        out[ours] = value.clone()
    missing = [k for k in own if k not in out]
    if missing:
        raise ConversionError(f'{len(missing)} tensors of our model get no value from the '
                              f'source, e.g. {missing[:5]}')
    return out, dict(source_tensors=len(state), dropped_wrapper_tensors=dropped)


def _to_our_row_order(name: str, value: torch.Tensor) -> torch.Tensor:
    if name.endswith('.0.conv.weight'):  # the tower's 3x3 conv: upside down
        return value.flip(-2)
    if '__offset.1.' in name:  # (d_col, d_row) output: d_row changes sign
        sign = torch.ones(value.shape[0], dtype=value.dtype)
        sign[1] = -1
        return value * sign.view(-1, *([1] * (value.dim() - 1)))
    return value


# -- detection checkpoints (HCIS-Lab/GaussianLSS-3D-Detection) ----------------------------------
_ENC = 'pts_bbox_head.transformer.encoder.'
_DEC = 'pts_bbox_head.transformer.decoder.decoder_layer.'
_DET_BRANCHES = {'feats': 'feat_branch', 'depth': 'depth_branch', 'opacity': 'opacity_branch'}
# their frozen L1 weights (an nn.Parameter with requires_grad=False; ours a config value)
_DET_DROPPED = ('pts_bbox_head.code_weights', )
_DET_BINS = _ENC + 'bins'  # their bin centres, a persistent buffer: checked against ours
# their config's class_names (configs/r50_nuimg_704x256.py): the order of their class rows
THEIR_DET_CLASSES = ('car', 'truck', 'construction_vehicle', 'bus', 'trailer', 'barrier',
                     'motorcycle', 'bicycle', 'pedestrian', 'traffic_cone')
# mmdet3d's NuScenesDataset order, which our detection configs use
MMDET3D_DET_CLASSES = ('car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle',
                       'motorcycle', 'pedestrian', 'traffic_cone', 'barrier')


class DetectionKeyMap:
    """Maps the keys of the authors' detection checkpoint onto a built
    ``GaussianLSSBEVFormerDet`` (ResNet + [FPN, AlignConcatNeck] + ``GaussianLSSTransform`` +
    ``GaussianLSSSparseQueryHead``)."""

    def __init__(self, model: torch.nn.Module) -> None:
        own = model.state_dict()
        # the neck list runs as a Sequential: FPN = img_neck.0; a bare FPN neck is img_neck
        for prefix in ('img_neck.0.', 'img_neck.'):
            if prefix + 'lateral_convs.0.conv.weight' in own:
                self.fpn_prefix = prefix
                break
        else:
            raise ConversionError('the target model has no FPN in its img_neck (expected '
                                  "img_neck=[dict(type='mmdet.FPN', ...), "
                                  "dict(type='AlignConcatNeck', ...)], their neck first)")
        vt = model.view_transform
        branch = getattr(vt, 'feat_branch', None)
        if not isinstance(branch, torch.nn.Sequential) or getattr(vt, 'bev_convs', None) is None:
            raise ConversionError('the target view_transform must be a GaussianLSSTransform with '
                                  'mid_channels=256, ray_embedding, position_embedding and '
                                  'bev_convs=(7, 3) (their encoder)')
        self.branch_out = len(branch) - 1  # index of the 1x1 output conv

    def __call__(self, key: str) -> str:
        try:
            return self._map(key)
        except (AttributeError, KeyError, IndexError, TypeError, ValueError):
            raise ConversionError(f'no place in our model for their key {key!r}') from None

    def _map(self, key: str) -> str:
        if key.startswith('img_backbone.'):  # mmdet 2.x ResNet = mmdet 3.x ResNet
            return key
        if key.startswith(('img_neck.lateral_convs.', 'img_neck.fpn_convs.')):
            return self.fpn_prefix + key[len('img_neck.'):]
        if key.startswith(_DEC):  # the shared layer: the same module names
            return 'bbox_head.layer.' + key[len(_DEC):]
        if key in ('pts_bbox_head.init_query_bbox.weight', 'pts_bbox_head.label_enc.weight'):
            return 'bbox_head.' + key[len('pts_bbox_head.'):]
        if not key.startswith(_ENC):
            raise KeyError(key)
        rest = key[len(_ENC):]
        m = re.fullmatch(r'(feats|depth|opacity)\.([013])\.(.+)', rest)
        if m:  # Sequential(conv3x3, BN, ReLU, conv1x1)
            layer = {'0': '0.conv', '1': '0.bn', '3': str(self.branch_out)}[m[2]]
            return f'view_transform.{_DET_BRANCHES[m[1]]}.{layer}.{m[3]}'
        m = re.fullmatch(r'(ray_embed|pos_embed)\.([02])\.(.+)', rest)
        if m:  # Sequential(Linear, ReLU, Linear)
            return f'view_transform.{m[1]}.{m[2]}.{m[3]}'
        m = re.fullmatch(r'gs_render\.conv\.([013])\.(.+)', rest)
        if m:  # Sequential(conv7x7, BN, ReLU, conv3x3), no biases
            layer = {'0': '0.conv', '1': '0.bn', '3': '1'}[m[1]]
            return f'view_transform.bev_convs.{layer}.{m[2]}'
        raise KeyError(key)


def detection_state(src: dict) -> dict[str, torch.Tensor]:
    """The tensors of their detection checkpoint (mmcv ``{'state_dict': ..., 'meta': ...}`` or
    a plain state dict)."""
    state = src.get('state_dict', src) if isinstance(src, dict) else None
    if not isinstance(state, dict) or not state or not all(
            isinstance(v, torch.Tensor) for v in state.values()):
        raise ConversionError('the source holds no state dict of tensors (expected an mmcv '
                              "checkpoint with 'state_dict' or a plain state dict)")
    return state


def class_permutation(classes: Sequence[str]) -> list[int]:
    """``perm[i]``: the row of their class tensors that holds our class ``classes[i]``."""
    unknown = [c for c in classes if c not in THEIR_DET_CLASSES]
    if unknown or len(set(classes)) != len(classes):
        detail = f'; unknown: {unknown}' if unknown else ''
        raise ConversionError(f'the target classes {list(classes)} must be distinct names '
                              f'from their checkpoint\'s {list(THEIR_DET_CLASSES)}{detail}')
    return [THEIR_DET_CLASSES.index(c) for c in classes]


def _class_rows(state: dict[str, torch.Tensor]) -> dict[str, int]:
    """Their tensors whose leading rows are classes -> how many rows follow the classes (the
    classifier's last Linear: 0; ``label_enc``: 1, its "no object" row)."""
    cls = [(int(m[1]), key) for key in state
           if (m := re.fullmatch(re.escape(_DEC) + r'cls_branch\.(\d+)\.(weight|bias)', key))]
    last = max((i for i, _ in cls), default=None)
    rows = {key: 0 for i, key in cls if i == last}
    if 'pts_bbox_head.label_enc.weight' in state:
        rows['pts_bbox_head.label_enc.weight'] = 1
    return rows


def convert_detection(src: dict, model: torch.nn.Module, classes: Sequence[str] | None = None
                      ) -> tuple[dict[str, torch.Tensor], dict]:
    """Our state dict for a built ``GaussianLSSBEVFormerDet`` from their detection checkpoint.

    Every tensor by name (see the module docstring), unchanged except the class rows, which
    are put in the order of ``classes`` (default: mmdet3d's nuScenes order); their
    ``code_weights`` are dropped, their depth-bin centres checked against the target's.
    Raises :class:`ConversionError` naming any key that does not fit."""
    if not hasattr(model, 'bbox_head') or not hasattr(model, 'view_transform'):
        raise ConversionError('a detection checkpoint needs a GaussianLSSBEVFormerDet (the '
                              'target model has no bbox_head / view_transform)')
    classes = tuple(MMDET3D_DET_CLASSES if classes is None else classes)
    num_classes = getattr(model.bbox_head, 'num_classes', len(classes))
    if len(classes) != num_classes:
        raise ConversionError(f'{len(classes)} target classes {list(classes)} for a head with '
                              f'num_classes={num_classes}')
    perm = torch.tensor(class_permutation(classes))
    state = detection_state(src)
    class_rows = _class_rows(state)
    key_map = DetectionKeyMap(model)
    own = model.state_dict()
    out: dict[str, torch.Tensor] = {}
    dropped = []
    for key, value in state.items():
        if key in _DET_DROPPED:
            dropped.append(key)
            continue
        if key == _DET_BINS:
            ours = model.view_transform.depth_bins.to(value)
            if value.shape != ours.shape or not torch.allclose(value, ours, atol=1e-4):
                raise ConversionError(
                    f'their {key!r} (depth bin centres {value.flatten()[:3].tolist()}..., '
                    f'{value.numel()} bins) differ from the target view_transform\'s '
                    f'({ours[:3].tolist()}..., {ours.numel()}): set its depth_range / '
                    'num_depth_bins to theirs')
            dropped.append(key)
            continue
        ours = key_map(key)
        _check_target(key, ours, value, own, out)
        if key in class_rows:
            if value.shape[0] != len(THEIR_DET_CLASSES) + class_rows[key]:
                raise ConversionError(
                    f'their {key!r} has {value.shape[0]} rows; their '
                    f'{len(THEIR_DET_CLASSES)} classes need {len(THEIR_DET_CLASSES)} + '
                    f'{class_rows[key]}')
            value = torch.cat([value[perm], value[len(THEIR_DET_CLASSES):]])
        out[ours] = value.clone()
    missing = [k for k in own if k not in out]
    if missing:
        raise ConversionError(f'{len(missing)} tensors of our model get no value from the '
                              f'source, e.g. {missing[:5]}')
    return out, dict(kind='detection', source_tensors=len(state), dropped_tensors=dropped,
                     classes=list(classes), permuted_tensors=sorted(class_rows))


def build_model(config: str) -> torch.nn.Module:
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules
    from mmengine.config import Config

    register_all_modules()
    cfg = Config.fromfile(config)
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers the plugin)
    return MODELS.build(cfg.model)


def config_classes(config: str) -> list[str] | None:
    """The class order of a config: its ``class_names`` (our dataset bases define it), else
    the training set's ``metainfo.classes``, else None."""
    from mmengine.config import Config

    cfg = Config.fromfile(config)
    if cfg.get('class_names'):
        return list(cfg.class_names)
    classes = cfg.get('train_dataloader', {}).get('dataset', {}).get('metainfo', {}).get(
        'classes')
    return list(classes) if classes else None


def _shown(path: Path) -> str:
    try:
        return str(Path(path).relative_to(REPO))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('src', help="the authors' checkpoint (.ckpt or state dict)")
    parser.add_argument('dst', help='where to write the converted mmengine checkpoint')
    parser.add_argument('--config', default=None,
                        help='the config whose model receives the weights (default: by the '
                             f'checkpoint, {_shown(DEFAULT_CONFIG)} for a vehicle, '
                             f'{_shown(DEFAULT_PED_CONFIG)} for a pedestrian, '
                             f'{_shown(DEFAULT_MAP_CONFIG)} for a map checkpoint, '
                             f'{_shown(DEFAULT_DET_CONFIG)} for a detection checkpoint)')
    args = parser.parse_args(argv)
    src_path = Path(args.src)
    if not src_path.is_file():
        parser.error(f'{src_path} does not exist')
    src = torch.load(src_path, map_location='cpu')
    kind = checkpoint_kind(src)
    config = args.config or str(default_config(src))
    if not Path(config).is_file():
        parser.error(f'the config {config} (for a {kind} checkpoint) does not exist')
    try:
        classes = config_classes(config) if kind == 'detection' else None
        state, info = convert(src, build_model(config), classes)
    except ConversionError as exc:
        print(f'convert_official_checkpoint: {src_path}: {exc}', file=sys.stderr)
        return 1
    torch.save(dict(state_dict=state, meta=dict(converted_from=str(src_path), config=config,
                                                **info)), args.dst)
    if kind == 'detection':
        left = f'{len(info["dropped_tensors"])} checked or unused tensors left out: ' + \
            ', '.join(info['dropped_tensors']) + '; class rows put in the order ' + \
            ', '.join(info['classes'])
    else:
        left = f'{info["dropped_wrapper_tensors"]} loss/metric tensors left out'
    print(f'wrote {args.dst}: {len(state)} tensors from {info["source_tensors"]} of '
          f'{src_path.name} ({kind} checkpoint; {left})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
