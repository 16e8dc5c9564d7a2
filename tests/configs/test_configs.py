"""Every config loads and its model builds; the CPU quickstart model runs a tiny forward."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
# configs/bevfusion/ inherit mmdetection3d's projects/BEVFusion config (MMDET3D_ROOT) and need
# that project importable, which CI does not have; their pipeline is BEVFusion's, not this
# project's. tests/detectors/test_bevfusion_camera.py loads, builds and trains them instead.
CONFIGS = sorted(p for p in (REPO / 'configs').rglob('*.py')
                 if '_base_' not in p.parts and 'bevfusion' not in p.parts)
QUICKSTART = REPO / 'configs' / 'quickstart' / 'gaussianlss_quickstart_cpu.py'
_BACKBONES: dict[str, object] = {}


def test_configs_found():
    names = {p.name for p in CONFIGS}
    for expected in ('gaussianlss_effb4_224x480_vehicle.py',
                     'gaussianlss_effb4_448x800_vehicle_vis.py',
                     'gaussianlss_effb4_224x480_pedestrian.py', 'gaussianlss_effb4_224x480_map.py',
                     'gaussianlss_effb4_224x480_map_official.py',
                     'lss_effb4_224x480_vehicle.py', 'gaussianlss_quickstart_cpu.py'):
        assert expected in names


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.stem)
def test_config_loads_and_builds(path):
    from mmdet3d.registry import METRICS, MODELS

    from projects.GaussianLSS.gaussianlss.camera_bev_base import CameraBEVBase

    cfg = Config.fromfile(str(path))
    assert cfg.default_scope == 'mmdet3d'
    assert 'projects.GaussianLSS.gaussianlss' in cfg.custom_imports.imports
    m = cfg.model
    # the backbone is the slow part: build each distinct one once, the rest every time
    key = repr(m.img_backbone)
    if key not in _BACKBONES:
        _BACKBONES[key] = MODELS.build(copy.deepcopy(m.img_backbone))
    backbone = _BACKBONES[key]
    x = torch.zeros(1, 3, 64, 64)
    feats = backbone(x)
    necks = list(m.img_neck) if isinstance(m.img_neck, list) else [m.img_neck]
    neck = CameraBEVBase.build_img_neck(m.img_neck)
    assert [f.shape[1] for f in feats[:len(necks[0].in_channels)]] == list(
        necks[0].in_channels)
    vt = MODELS.build(m.view_transform)
    if len(necks) == 1:
        assert [64 // f.shape[-1] for f in feats[:2]] == [8, 16]  # strides 8 and 16
        assert vt.in_channels == m.img_neck.out_channels
    else:  # a sequence of necks (the authors' detector: FPN on C4 + C5, then AlignConcat)
        out = neck(feats)[0]
        assert out.shape[1] == vt.in_channels
        assert 64 // out.shape[-1] == 16  # the lifted map: stride 16
    if 'bev_decoder' in m:  # segmentor
        dec = MODELS.build(m.bev_decoder)
        head = MODELS.build(m.bev_head)
        assert dec.in_channels == vt.out_channels
        assert neck is not None and head is not None
    else:  # detector: the whole model, with the shared backbone swapped in after the build
        det = copy.deepcopy(m)
        det.img_backbone = dict(type='GaussianLSSTimmBackbone', model_name='regnetx_002',
                                out_indices=(2, 3))
        model = MODELS.build(det)
        assert model.view_transform.out_channels == vt.out_channels
        assert hasattr(model, 'pts_bbox_head') or hasattr(model, 'bbox_head')
    # image size of the model and the pipelines agree
    train_set = cfg.train_dataloader.dataset
    while 'pipeline' not in train_set:  # a wrapper (GaussianLSSCBGSDataset): the set inside
        train_set = train_set.dataset
    final = [t.final_size for t in train_set.pipeline if t.type == 'GaussianLSSImageAug']
    assert tuple(final[0]) == tuple(m.view_transform.image_size)
    grid = [t for t in cfg.val_dataloader.dataset.pipeline if t.type == 'GaussianLSSBEVTargets']
    assert grid or 'bev_decoder' not in m, 'a segmentation config needs GaussianLSSBEVTargets'
    for t in grid:
        assert tuple(t.bev_range) == tuple(m.view_transform.bev_range)
    evaluators = cfg.val_evaluator if isinstance(cfg.val_evaluator, list) else [cfg.val_evaluator]
    for evaluator in evaluators:
        METRICS.build(evaluator)


def _camera_metas(n: int, image_size: tuple[int, int]) -> dict:
    """Six cameras 1.5 m up, yaw 60 degrees apart, 800x450-like intrinsics scaled to the input."""
    h, w = image_size
    k = np.array([[0.5 * w, 0, w / 2, 0], [0, 0.5 * w, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    l2c = []
    for i in range(n):
        yaw = i * np.pi / 3
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        r = np.stack([right, [0, 0, -1.0], fwd])
        e = np.eye(4)
        e[:3, :3] = r
        e[:3, 3] = -r @ np.array([0, 0, 1.5])
        l2c.append(e)
    l2c = np.stack(l2c)
    cam2img = np.tile(k, (n, 1, 1))
    return dict(cam2img=cam2img, lidar2cam=l2c, lidar2img=cam2img @ l2c,
                cam2lidar=np.linalg.inv(l2c), img_aug_matrix=np.tile(np.eye(4), (n, 1, 1)),
                lidar_aug_matrix=np.eye(4), img_shape=image_size, pad_shape=image_size,
                bev_target_groups=['vehicle', 'pedestrian'])


def test_quickstart_model_forward_loss_predict():
    from mmdet3d.registry import MODELS
    from mmdet3d.structures import Det3DDataSample
    from mmengine.structures import PixelData

    cfg = Config.fromfile(str(QUICKSTART))
    model = MODELS.build(cfg.model)
    model.init_weights()
    n, (h, w) = 6, cfg.image_size
    hb = int(round((cfg.bev_range[3] - cfg.bev_range[1]) / cfg.bev_resolution))
    sample = Det3DDataSample()
    sample.set_metainfo(_camera_metas(n, (h, w)))
    seg = torch.zeros(2, hb, hb)
    seg[0, 40:44, 50:52] = 1
    sample.gt_bev = PixelData(seg=seg, center=seg.clone(), offset=torch.zeros(4, hb, hb),
                              visibility=(seg * 3).long())
    data = dict(inputs=dict(img=[torch.randint(0, 255, (n, 3, h, w), dtype=torch.uint8)]),
                data_samples=[sample])
    model.train()
    batch = model.data_preprocessor(data, True)
    losses = model(**batch, mode='loss')
    assert {'loss_vehicle_seg', 'loss_vehicle_center', 'loss_vehicle_offset'} <= set(losses)
    total = sum(v for k, v in losses.items() if 'loss' in k)
    assert torch.isfinite(total)
    total.backward()
    assert model.img_backbone.model.stem.conv.weight.grad is not None
    model.eval()
    # the view transformer's result (its aux) of the predict, as it returns it
    results = []
    handle = model.view_transform.register_forward_hook(lambda m, i, o: results.append(o))
    try:
        with torch.no_grad():
            out = model(**model.data_preprocessor(data, False), mode='predict')
    finally:
        handle.remove()
    pred = out[0].pred_bev
    assert pred.seg.shape == (1, hb, hb) and pred.groups == ['vehicle']
    assert float(pred.seg.min()) >= 0 and float(pred.seg.max()) <= 1
    assert len(results) == 1 and results[0].aux.opacity.shape[:2] == (1, n)


def test_lss_configs_differ_only_in_the_view_transform():
    pairs = [('quickstart/gaussianlss_quickstart_cpu.py', 'quickstart/lss_quickstart_cpu.py'),
             ('gaussianlss/gaussianlss_effb4_224x480_vehicle.py',
              'gaussianlss/lss_effb4_224x480_vehicle.py')]
    for a, b in pairs:
        ca = Config.fromfile(str(REPO / 'configs' / a))
        cb = Config.fromfile(str(REPO / 'configs' / b))
        assert cb.model.view_transform.type == 'LSSBaselineTransform'
        for key in ca.model:
            if key != 'view_transform':
                assert ca.model[key] == cb.model[key], key
        assert ca.train_dataloader == cb.train_dataloader
        assert ca.optim_wrapper == cb.optim_wrapper


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.stem)
def test_every_trainable_parameter_gets_a_gradient(path, tiny_nuscenes_root):
    """One training forward + backward of the config's model on a sample of its own train
    pipeline (tiny synthetic set): every parameter with ``requires_grad`` must receive a
    gradient. A parameter outside the autograd graph of the loss is what makes DDP with
    ``find_unused_parameters=False`` stop at the second iteration ("Expected to have finished
    reduction in the prior iteration ..."), so every config must pass this to train on
    several GPUs."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.dataset import pseudo_collate

    cfg = Config.fromfile(str(path))
    ds_cfg = copy.deepcopy(cfg.train_dataloader.dataset)
    while 'dataset' in ds_cfg:  # dataset wrappers (CBGS, repeat)
        ds_cfg = ds_cfg.dataset
    ds_cfg.data_root = str(tiny_nuscenes_root) + '/'
    ds_cfg.ann_file = 'nuscenes_infos_train.pkl'  # the *_nus-mini configs name another file
    ds_cfg.pop('indices', None)
    for stage in ds_cfg.pipeline:
        if 'data_root' in stage:  # GaussianLSSMapLayers reads the map files itself
            stage.data_root = ds_cfg.data_root
    dataset = DATASETS.build(ds_cfg)
    torch.manual_seed(0)
    model = MODELS.build(_random_init(cfg.model))
    model.init_weights()
    model.train()
    data = model.data_preprocessor(pseudo_collate([_first_views(dataset[0], 2)]), True)
    losses = model(**data, mode='loss')
    loss, _ = model.parse_losses(losses)
    assert torch.isfinite(loss), losses
    loss.backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    no_grad = [n for n, p in trainable if p.grad is None]
    assert trainable and not no_grad, (
        f'{len(no_grad)} of {len(trainable)} trainable parameters got no gradient: '
        f'{no_grad[:8]}')


def _first_views(item: dict, k: int) -> dict:
    """A packed sample cut to its first ``k`` camera views (images, every per-view
    metainfo entry and the LiDAR depth target): the same model and losses at a fraction of the memory (the 448x800
    configs need ~11 GB with six views)."""
    img = item['inputs']['img']
    n = img.shape[0]
    item['inputs']['img'] = img[:k]
    sample = item['data_samples']
    per_view = {key: value[:k] for key, value in sample.metainfo.items()
                if isinstance(value, (list, tuple, np.ndarray)) and len(value) == n and
                key not in ('img_shape', 'pad_shape', 'ori_shape', 'box_type_3d')}
    sample.set_metainfo(per_view)
    if 'gt_depth' in sample:  # the LiDAR depth target, (N, fH, fW)
        sample.gt_depth = sample.gt_depth[:k]
    return item


def _random_init(model_cfg):
    """The model config with its pretrained backbone weights switched off (nothing to fetch)."""
    model_cfg = copy.deepcopy(model_cfg)
    backbone = model_cfg.img_backbone
    if backbone.type == 'GaussianLSSTimmBackbone':
        backbone.pretrained = False
    else:
        backbone.init_cfg = None
    return model_cfg


def test_nuscenes_configs_start_from_pretrained_backbones_and_quickstarts_do_not():
    """The nuScenes configs load ImageNet / nuImages backbone weights when training starts (as
    the authors' runs did); the CPU quickstarts ask for random weights explicitly."""
    for path in CONFIGS:
        backbone = Config.fromfile(str(path)).model.img_backbone
        if 'quickstart' in path.parts:
            assert backbone.pretrained is False and backbone.get('checkpoint') is None, path.name
        elif backbone.type == 'GaussianLSSTimmBackbone':
            assert backbone.pretrained is True, path.name
            assert backbone.model_name == 'tf_efficientnet_b4.aa_in1k', path.name
        else:
            assert backbone.init_cfg.type == 'GaussianLSSPretrained', path.name
            assert backbone.init_cfg.checkpoint, path.name


_EFFB4_PRETRAINED = [p for p in CONFIGS if 'quickstart' not in p.parts and (
    lambda b: b.type == 'GaussianLSSTimmBackbone' and b.pretrained is True
    and b.model_name.partition('.')[0] == 'tf_efficientnet_b4')(
        Config.fromfile(str(p)).model.img_backbone)]


def test_effb4_configs_exist():
    names = {p.name for p in _EFFB4_PRETRAINED}
    assert 'gaussianlss_effb4_224x480_vehicle_official.py' in names
    assert 'gaussianlss_effb4_224x480_vehicle.py' in names


@pytest.mark.parametrize('path', _EFFB4_PRETRAINED, ids=lambda p: p.stem)
def test_effb4_configs_resolve_the_authors_imagenet_weights(path):
    """Every nuScenes config with a pretrained tf_efficientnet_b4 makes timm resolve the
    AutoAugment ImageNet weights (``aa_in1k``, the TensorFlow checkpoint efficientnet_pytorch's
    ``from_pretrained`` ports), not timm's default tag (Noisy-Student ``ns_jft_in1k``). The
    pretrained config is the one timm attaches to the model it builds; building downloads
    nothing (the backbone loads weights only in ``init_weights``)."""
    from mmdet3d.registry import MODELS

    cfg = Config.fromfile(str(path)).model.img_backbone
    key = repr(cfg)
    if key not in _BACKBONES:
        _BACKBONES[key] = MODELS.build(copy.deepcopy(cfg))
    backbone = _BACKBONES[key]
    resolved = backbone.model.pretrained_cfg
    assert backbone.pretrained_tag == 'aa_in1k', path.name
    assert resolved['tag'] == 'aa_in1k', path.name
    assert resolved['hf_hub_id'] == 'timm/tf_efficientnet_b4.aa_in1k', path.name
    assert resolved['url'].endswith('/tf_efficientnet_b4_aa-818f208c.pth'), path.name


OFFICIAL = [p for p in CONFIGS if '_official' in p.stem]


def test_official_configs_take_the_authors_mean_gradient_and_the_others_the_exact_one():
    """The authors' rasterizer multiplies the gradient of the Gaussian means by 0.5 W / 0.5 H
    (their backward.cu): every ``_official`` config with Gaussians asks for it
    (``mean_grad='authors'``), every other config keeps the exact gradient."""
    official = 0
    for path in CONFIGS:
        vt = Config.fromfile(str(path)).model.view_transform
        if vt.type != 'GaussianLSSTransform':
            continue
        if path in OFFICIAL:
            assert vt.mean_grad == 'authors', path.name
            official += 1
        else:
            assert vt.get('mean_grad', 'exact') == 'exact', path.name
    # vehicle, vis, 50e, map, pedestrian; detection nuScenes, mini, mini CPU
    assert official == 8


def test_official_50e_differs_from_the_official_config_only_in_the_schedule_length():
    """The paper's 50 epochs vs the authors' code's 360,000 steps (about 102 epochs at batch
    8): one config each, the same in everything but the OneCycle length."""
    code = Config.fromfile(str(GLSS / 'gaussianlss_effb4_224x480_vehicle_official.py'))
    paper = Config.fromfile(str(GLSS / 'gaussianlss_effb4_224x480_vehicle_official_50e.py'))
    train_samples, total_batch = 28130, code.auto_scale_lr.base_batch_size
    per_epoch = -(-train_samples // total_batch)  # 3,517: the last batch is kept
    assert code.val_interval == per_epoch == paper.val_interval
    assert code.train_cfg.max_iters == 360000
    assert round(code.train_cfg.max_iters * total_batch / train_samples, 1) == 102.4
    assert paper.train_cfg.max_iters == 50 * per_epoch == 175850
    [c], [p] = code.param_scheduler, paper.param_scheduler
    assert (c.total_steps, c.end, p.total_steps, p.end) == (360000, ) * 2 + (175850, ) * 2
    assert {k: v for k, v in p.items() if k not in ('total_steps', 'end')} == \
        {k: v for k, v in c.items() if k not in ('total_steps', 'end')}
    a, b = code.to_dict(), paper.to_dict()
    assert {k for k in set(a) | set(b) if a.get(k) != b.get(k)} == \
        {'max_iters', 'param_scheduler', 'train_cfg'}


def test_official_pedestrian_config_is_the_official_vehicle_one_with_the_pedestrian_group():
    """Their pedestrian run (``+experiment=GaussianLSS data=nuscenes_ped``): the vehicle run's
    model, schedule, render, gradient and initialisation with the ``ped`` towers and
    ``min_visibility: 2``; only the head's group, the visibility and the metric differ."""
    veh = Config.fromfile(str(GLSS / 'gaussianlss_effb4_224x480_vehicle_official.py'))
    ped = Config.fromfile(str(GLSS / 'gaussianlss_effb4_224x480_pedestrian_official.py'))
    head, vhead = ped.model.bev_head.to_dict(), veh.model.bev_head.to_dict()
    assert {k for k in set(head) | set(vhead) if head.get(k) != vhead.get(k)} == \
        {'groups', 'min_visibility'}
    assert head['groups'] == ('pedestrian', ) and head['min_visibility'] == 2
    assert (head['with_seg'], head['with_center'], head['with_offset']) == (True, ) * 3
    for key in veh.model:
        if key != 'bev_head':
            assert ped.model[key] == veh.model[key], key
    assert ped.model.view_transform.bev_scales == (200, )
    for ev in (ped.val_evaluator, ped.test_evaluator):
        assert ev.classes == ['pedestrian'] and ev.min_visibility == 2
    assert ped.default_hooks.checkpoint.save_best == 'pedestrian/iou_max'
    for key in ('train_dataloader', 'val_dataloader', 'optim_wrapper', 'param_scheduler',
                'train_cfg', 'auto_scale_lr'):
        assert ped[key] == veh[key], key


def _trainable(module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def test_official_vehicle_model_has_the_authors_parameter_count():
    """The trainable parameters of the ``_official`` vehicle model, part by part, equal the
    authors' modules (EfficientNet-B4 blocks 0-21; AGPNeck's three branches; BevEncode;
    SegHead with vehicle, centre and offset towers), counted from their code as
    docs/reproduction.md says; the paper-default config adds only its scale-fusion layer."""
    from mmdet3d.registry import MODELS

    official = MODELS.build(Config.fromfile(str(
        REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_official.py')).model)
    parts = {k: _trainable(getattr(official, k))
             for k in ('img_backbone', 'img_neck', 'view_transform', 'bev_decoder', 'bev_head')}
    assert parts == dict(img_backbone=3_635_984, img_neck=0, view_transform=1_967_041,
                         bev_decoder=2_273_280, bev_head=443_652)
    assert _trainable(official) == 8_319_957
    paper = MODELS.build(Config.fromfile(str(
        REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_vehicle.py')).model)
    fusion = _trainable(paper.view_transform.fusion)
    assert fusion == 3 * 128 * 128 + 128  # one C x C mix per scale and a bias
    assert _trainable(paper) == 8_319_957 + fusion


def test_pedestrian_configs_filter_by_visibility():
    """Paper Table 2 evaluates pedestrians with visibility filtering (token >= 2): the head's
    losses and the metric of every pedestrian config must apply it."""
    peds = [p for p in CONFIGS if 'pedestrian' in p.stem]
    assert peds
    for path in peds:
        cfg = Config.fromfile(str(path))
        assert cfg.model.bev_head.groups == ('pedestrian', )
        assert cfg.model.bev_head.min_visibility == 2, path.name
        for evaluator in (cfg.val_evaluator, cfg.test_evaluator):
            assert evaluator.min_visibility == 2 and evaluator.classes == ['pedestrian']


# --- the paper's ablation grid -------------------------------------------------------------
GLSS = REPO / 'configs' / 'gaussianlss'
DEFAULT = GLSS / 'gaussianlss_effb4_224x480_vehicle.py'
# the paper's supplementary table "Ablation study on depth settings": (range, bins) -> IoU
PAPER_DEPTH = {((1.0, 61.0), 32): '37.7', ((1.0, 61.0), 64): '38.3', ((1.0, 61.0), 128): '37.8',
               ((0.5, 71.0), 32): '37.7', ((0.5, 71.0), 64): '37.9', ((0.5, 71.0), 128): '37.6'}
# the paper's Figure 4 (its source gives the plotted coordinates): k -> IoU
PAPER_K = {0.25: '37.4', 0.5: '38.0', 0.75: '37.5', 1.0: '38.3', 1.25: '37.5', 1.5: '36.8',
           1.75: '34.5', 2.0: '25.6'}


def _header(path: Path) -> str:
    """The leading comment block of a config, one string."""
    lines = []
    for line in path.read_text().splitlines():
        if not line.startswith('#'):
            break
        lines.append(line.lstrip('#').strip())
    return ' '.join(lines)


def _assert_only_view_transform_keys_differ(path: Path, keys: set[str]) -> dict:
    """The config's model is the default's but for ``keys`` of ``model.view_transform``."""
    base, cfg = Config.fromfile(str(DEFAULT)), Config.fromfile(str(path))
    for key in base.model:
        if key != 'view_transform':
            assert cfg.model[key] == base.model[key], (path.name, key)
    vt, vt0 = cfg.model.view_transform.to_dict(), base.model.view_transform.to_dict()
    assert {k for k in set(vt) | set(vt0) if vt.get(k) != vt0.get(k)} <= keys, path.name
    assert cfg.train_dataloader == base.train_dataloader and cfg.optim_wrapper == base.optim_wrapper
    return vt


def test_depth_ablation_configs_are_the_papers_grid():
    """One leaf per cell of the paper's depth table, (1, 61) m and (0.5, 71) m x 32/64/128
    bins, each differing from the default only in the depth range and bins; no other depth
    configs (the former 1-51 m one is not in the paper)."""
    import re
    paths = sorted(GLSS.glob('*_depth*.py'))
    found = {}
    for path in paths:
        m = re.fullmatch(r'gaussianlss_effb4_224x480_vehicle_depth([\d.]+)-(\d+)m_(\d+)bins',
                         path.stem)
        assert m, path.name
        vt = _assert_only_view_transform_keys_differ(path, {'depth_range', 'num_depth_bins'})
        cell = (tuple(float(v) for v in vt['depth_range']), vt['num_depth_bins'])
        assert cell == ((float(m[1]), float(m[2])), int(m[3])), path.name  # name = values
        found[cell] = path
        assert f'{PAPER_DEPTH[cell]} IoU' in _header(path), path.name
    assert set(found) == set(PAPER_DEPTH) and len(paths) == len(PAPER_DEPTH)
    default_vt = Config.fromfile(str(DEFAULT)).model.view_transform
    assert (tuple(default_vt.depth_range), default_vt.num_depth_bins) == ((1.0, 61.0), 64)


def test_k_sweep_configs_are_the_papers_eight_values():
    """Figure 4's k = 0.25, 0.5, ..., 2.0: one leaf each, named _k<digits of k>, differing
    from the default only in error_tolerance, each header citing the figure's value."""
    paths = sorted(GLSS.glob('gaussianlss_effb4_224x480_vehicle_k*.py'))
    ks = {}
    for path in paths:
        vt = _assert_only_view_transform_keys_differ(path, {'error_tolerance'})
        k = float(vt['error_tolerance'])
        assert path.stem.rsplit('_', 1)[1] == 'k' + f'{k:g}'.replace('.', '').ljust(2, '0'), \
            path.name
        ks[k] = path
        header = _header(path)
        assert 'Figure 4' in header and f'{PAPER_K[k]} IoU' in header, path.name
    assert sorted(ks) == [0.25 * i for i in range(1, 9)] == sorted(PAPER_K)
    assert len(paths) == 8


def test_predicted_extent_config_is_the_figure_4_red_dot():
    path = GLSS / 'gaussianlss_effb4_224x480_vehicle_predicted_extent.py'
    vt = _assert_only_view_transform_keys_differ(path, {'spread', 'error_tolerance'})
    assert vt['spread'] == 'predicted' and vt['error_tolerance'] == 1.0
    assert Config.fromfile(str(DEFAULT)).model.view_transform.get(
        'spread', 'uncertainty') == 'uncertainty'
    header = _header(path)
    assert 'Figure 4' in header and '37.0 IoU' in header


@pytest.mark.parametrize('path', sorted(GLSS.glob('*.py')), ids=lambda p: p.stem)
def test_every_leaf_config_header_names_its_paper_cell(path):
    """The header of every leaf config starts with the paper cell it reproduces: 'Paper Table N'
    / 'Paper Figure N' / 'Paper supplementary table ...' and the paper's number 'xx.x IoU', or
    'Paper: not in the paper' and why."""
    import re
    header = _header(path)
    if header.startswith('Paper: not in the paper'):
        return
    assert re.match(r'Paper (Table \d+|Figure \d+|supplementary table "[^"]+")', header), \
        f'{path.name}: the header must start with the paper cell, got {header[:80]!r}'
    assert re.search(r'\b\d{1,2}\.\d IoU\b', header), f'{path.name}: no paper number'
    for number in re.findall(r'\b(\d{1,2}\.\d) IoU\b', header):  # cited, not invented
        assert number in PAPER_TEXT_NUMBERS, (path.name, number)


# every IoU the paper's tables and Figure 4 state (Tables 1-3, the depth table, Figure 4, the
# map table)
PAPER_TEXT_NUMBERS = {'38.3', '40.6', '42.8', '46.1', '18.0', '15.0', '35.8', '36.9', '37.0',
                      '76.3', '46.3', '50.2', '38.7',
                      *PAPER_DEPTH.values(), *PAPER_K.values()}


def test_official_map_config_is_the_authors_map_run():
    """The ``_official`` map config: the official vehicle model and schedule with seven map
    layers, one tower each (7 x 147,841 parameters: 3x3 conv 128->128 without bias, BN, 1x1
    conv 128->1, as the authors' SegHead with multi_head), rasterised by the devkit's rules;
    its pipelines are the base pipelines plus the map stage, its metric lists the seven
    layers and the best checkpoint is chosen on their mean IoU."""
    from mmdet3d.registry import METRICS, MODELS

    layers = ['lane', 'road_segment', 'road_divider', 'lane_divider', 'ped_crossing', 'walkway',
              'carpark_area']
    cfg = Config.fromfile(str(
        REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_map_official.py'))
    base = Config.fromfile(str(
        REPO / 'configs/gaussianlss/gaussianlss_effb4_224x480_vehicle_official.py'))
    # model and schedule of the official vehicle run, only the head differs
    for key in cfg.model:
        if key != 'bev_head':
            assert cfg.model[key] == base.model[key], key
    assert cfg.model.view_transform.bev_scales == (200, )
    for key in ('optim_wrapper', 'param_scheduler', 'train_cfg'):
        assert cfg[key] == base[key], key
    head = MODELS.build(cfg.model.bev_head)
    assert head.map_towers == 'per_layer' and list(head.map_layers) == layers
    assert list(head.heads) == [f'map__{m}' for m in layers]
    assert _trainable(head) == 7 * 147_841
    x = torch.randn(1, 128, 8, 8)
    preds = head(x)
    assert sorted(preds) == sorted(f'map/{m}' for m in layers)
    assert all(v.shape == (1, 1, 8, 8) for v in preds.values())
    assert head.predict(preds)[0].map.shape == (7, 8, 8)
    # pipelines: the base's stages in order, the map stage before the packing
    for split in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        got = list(cfg[split].dataset.pipeline)
        want = list(base[split].dataset.pipeline)
        assert [s for s in got if s.type != 'GaussianLSSMapLayers'] == want, split
        i = [s.type for s in got].index('GaussianLSSMapLayers')
        assert got[i + 1].type == 'PackGaussianLSSInputs'
        stage = got[i]
        assert list(stage.layers) == layers
        assert (stage.fill_rule, stage.line_vertices, stage.line_width,
                stage.skip_invalid_polygons) == ('fillpoly', 'floor', 2, True)
    for evaluator in (cfg.val_evaluator, cfg.test_evaluator):
        assert evaluator.classes == layers and evaluator.min_visibility == 0
        METRICS.build(evaluator)
    assert cfg.default_hooks.checkpoint.save_best == 'mean/iou_max'
    assert cfg.default_hooks.checkpoint.rule == 'greater'
    # the whole model: the official vehicle model's 8,319,957 less its three object towers
    # (443,652) plus the seven map towers
    assert _trainable(MODELS.build(cfg.model)) == 8_319_957 - 443_652 + 7 * 147_841


# --- variants state only what differs ------------------------------------------------------
def _diff_paths(a, b, path=''):
    """The key paths (``a.b[2].c``) at which two plain config trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in set(a) | set(b):
            p = f'{path}.{k}' if path else str(k)
            if k not in a or k not in b:
                yield p
            else:
                yield from _diff_paths(a[k], b[k], p)
    elif isinstance(a, (list, tuple)) and type(a) is type(b) and len(a) == len(b):
        for i, (u, v) in enumerate(zip(a, b)):
            yield from _diff_paths(u, v, f'{path}[{i}]')
    elif a != b or type(a) is not type(b):
        yield path


def _dict(rel: str) -> dict:
    return Config.fromfile(str(REPO / 'configs' / rel)).to_dict()


def test_448x800_configs_differ_from_224x480_only_in_the_image_size():
    """The 448x800 configs are the 224x480 ones but for the image size (model and image stage)
    and the authors' scale_0_5 scale range of the image stage, in every pipeline."""
    import re
    for small, large in (('gaussianlss_effb4_224x480_vehicle.py',
                          'gaussianlss_effb4_448x800_vehicle.py'),
                         ('gaussianlss_effb4_224x480_vehicle_vis.py',
                          'gaussianlss_effb4_448x800_vehicle_vis.py')):
        a, b = _dict(f'gaussianlss/{small}'), _dict(f'gaussianlss/{large}')
        stage = r'(train_pipeline|test_pipeline|(train|val|test)_dataloader\.dataset\.pipeline)'
        allowed = re.compile(rf'(image_size|model\.view_transform\.image_size|'
                             rf'{stage}\[2\]\.(final_size|resize_lim))(\[\d\])?')
        paths = set(_diff_paths(a, b))
        assert paths and all(allowed.fullmatch(p) for p in paths), sorted(paths)
        assert b['image_size'] == b['model']['view_transform']['image_size'] == (448, 800)
        for split in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
            (aug, ) = [s for s in b[split]['dataset']['pipeline']
                       if s['type'] == 'GaussianLSSImageAug']
            assert aug['final_size'] == (448, 800) and aug['resize_lim'] == (0.495, 0.505)


def test_map_variants_are_the_base_pipelines_plus_their_map_stages():
    """The map configs insert their map stage before the packing of the vehicle pipelines; the
    detection + map config inserts the BEV targets and the map stage after the BEV
    augmentation of the detection pipelines (and loads the annotations at test)."""
    for leaf, base in (('gaussianlss/gaussianlss_effb4_224x480_map.py',
                        'gaussianlss/gaussianlss_effb4_224x480_vehicle.py'),
                       ('gaussianlss/gaussianlss_effb4_224x480_map_official.py',
                        'gaussianlss/gaussianlss_effb4_224x480_vehicle_official.py')):
        a, b = _dict(leaf), _dict(base)
        for split in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
            got, want = a[split]['dataset']['pipeline'], b[split]['dataset']['pipeline']
            assert got[:-2] + got[-1:] == want, (leaf, split)
            assert got[-2]['type'] == 'GaussianLSSMapLayers' and got[-1]['type'] == \
                'PackGaussianLSSInputs'
    a = _dict('detection/gaussianlss_r50_256x704_bevdet_vehicle-map_nus.py')
    b = _dict('detection/gaussianlss_r50_256x704_bevdet_nus.py')
    seg = ['GaussianLSSBEVTargets', 'GaussianLSSMapLayers']
    train = [s['type'] for s in a['train_dataloader']['dataset']['pipeline']]
    base_train = [s['type'] for s in b['train_dataloader']['dataset']['pipeline']]
    i = base_train.index('GaussianLSSBEVAug') + 1
    assert train == base_train[:i] + seg + base_train[i:]
    test = [s['type'] for s in a['test_dataloader']['dataset']['pipeline']]
    base_test = [s['type'] for s in b['test_dataloader']['dataset']['pipeline']]
    assert test == base_test[:1] + ['LoadGaussianLSSAnnotations3D'] + base_test[1:3] + seg + \
        base_test[3:]
    assert a['val_evaluator'][0] == b['val_evaluator']


def test_bevformer_quickstart_head_is_the_query_head_shrunk():
    """The CPU query head is the BEVFormer model's head but for its sizes and dropout, with the
    same matching."""
    full = _dict('detection/gaussianlss_r50_256x704_bevformer_nus.py')['model']
    cpu = _dict('quickstart/bevformer_quickstart_cpu.py')['model']
    paths = set(_diff_paths(full['bbox_head'], cpu['bbox_head']))
    assert paths == {'in_channels', 'num_query', 'embed_dims', 'num_layers', 'num_heads',
                     'feedforward_channels', 'dropout'}
    assert full['train_cfg'] == cpu['train_cfg']


def test_all_classes_configs_join_the_single_task_heads():
    """The all-classes configs: the vehicle and pedestrian groups and the map config's four
    layers in one head over one lifting and decoder; pedestrians filtered by visibility (>= 2)
    in the losses and the metric, vehicles not; the rest of each model is its single-task
    config's."""
    for leaf, vehicle, mapping, pedestrian in (
            ('gaussianlss/gaussianlss_effb4_224x480_all_classes.py',
             'gaussianlss/gaussianlss_effb4_224x480_vehicle.py',
             'gaussianlss/gaussianlss_effb4_224x480_map.py',
             'gaussianlss/gaussianlss_effb4_224x480_pedestrian.py'),
            ('quickstart/gaussianlss_all_classes_quickstart_cpu.py',
             'quickstart/gaussianlss_quickstart_cpu.py',
             'quickstart/gaussianlss_map_quickstart_cpu.py',
             'quickstart/gaussianlss_pedestrian_quickstart_cpu.py')):
        a, v, m, p = (_dict(x) for x in (leaf, vehicle, mapping, pedestrian))
        head = a['model']['bev_head']
        assert head['groups'] == ('vehicle', 'pedestrian'), leaf
        assert head['map_layers'] == m['model']['bev_head']['map_layers'] == (
            'drivable_area', 'ped_crossing', 'walkway', 'divider')
        assert head['min_visibility'] == {'pedestrian': 2}
        assert p['model']['bev_head']['min_visibility'] == 2
        for key in ('loss_seg', 'loss_center', 'loss_offset', 'seg_prior'):
            assert head[key] == v['model']['bev_head'][key], (leaf, key)
        assert head['loss_map'] == m['model']['bev_head']['loss_map'], leaf
        for key in v['model']:
            if key != 'bev_head':
                assert a['model'][key] == v['model'][key], (leaf, key)
        for split in ('train_dataloader', 'test_dataloader'):
            assert a[split] == m[split], (leaf, split)
        for ev in (a['val_evaluator'], a['test_evaluator']):
            assert ev['classes'] == ['vehicle', 'pedestrian', *head['map_layers']]
            assert ev['min_visibility'] == {'pedestrian': 2}
        assert a['optim_wrapper'] == v['optim_wrapper'] and \
            a['param_scheduler'] == v['param_scheduler']
