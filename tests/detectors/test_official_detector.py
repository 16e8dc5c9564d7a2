"""The authors' detector config (``configs/detection/gaussianlss_r50_256x704_official_nus*``)
and what it added: a list of image necks run in sequence, the per-view photometric stage,
the optimiser's learning-rate multipliers."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
OFFICIAL = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_official_nus.py'
OFFICIAL_CPU = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_official_nus-mini_cpu.py'
QUICKSTART = REPO / 'configs' / 'quickstart' / 'bevformer_quickstart_cpu.py'


def test_neck_list_is_a_sequential_run_in_order():
    """``img_neck=[FPN, AlignConcatNeck]``: one ``nn.Sequential``, the FPN's tuple fed whole
    to the second neck; the same as calling the two modules by hand."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    from projects.GaussianLSS.gaussianlss.camera_bev_base import CameraBEVBase

    necks = Config.fromfile(str(OFFICIAL)).model.img_neck
    torch.manual_seed(0)
    seq = CameraBEVBase.build_img_neck(necks)
    assert isinstance(seq, torch.nn.Sequential) and len(seq) == 2
    assert type(seq[0]).__name__ == 'FPN' and type(seq[1]).__name__ == 'AlignConcatNeck'
    feats = (torch.randn(2, 1024, 4, 11), torch.randn(2, 2048, 2, 6))
    out = seq(feats)
    assert isinstance(out, tuple) and out[0].shape == (2, 512, 4, 11)
    fpn = MODELS.build(necks[0])
    fpn.load_state_dict(seq[0].state_dict())
    ref = MODELS.build(necks[1])(fpn(feats))[0]
    torch.testing.assert_close(out[0], ref)
    with pytest.raises(ValueError, match='empty'):
        CameraBEVBase.build_img_neck([])


def test_detector_with_a_one_element_neck_list_equals_the_plain_neck():
    """``extract_img_feat`` (first map of the neck output) is the same with ``img_neck=cfg``
    and ``img_neck=[cfg]`` (weights moved from ``img_neck.*`` to ``img_neck.0.*``)."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    cfg = Config.fromfile(str(QUICKSTART)).model
    torch.manual_seed(0)
    plain = MODELS.build(copy.deepcopy(cfg)).eval()
    listed_cfg = copy.deepcopy(cfg)
    listed_cfg.img_neck = [cfg.img_neck]
    listed = MODELS.build(listed_cfg).eval()
    state = {(k.replace('img_neck.', 'img_neck.0.', 1) if k.startswith('img_neck.') else k): v
             for k, v in plain.state_dict().items()}
    listed.load_state_dict(state)
    imgs = torch.randn(1, 2, 3, *cfg.view_transform.image_size)
    with torch.no_grad():
        torch.testing.assert_close(listed.extract_img_feat(imgs), plain.extract_img_feat(imgs))


def test_multiview_photometric_draws_per_view_as_mmdet():
    """One mmdet ``PhotoMetricDistortion`` call per view in view order (so, seeded, exactly
    mmdet's output per view), float32 out, other keys untouched, views drawn independently."""
    from mmdet.datasets.transforms import PhotoMetricDistortion
    from mmdet3d.registry import TRANSFORMS

    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (16, 24, 3), dtype=np.uint8) for _ in range(6)]
    mats = np.tile(np.eye(4), (6, 1, 1))
    stage = TRANSFORMS.build(dict(type='GaussianLSSMultiViewPhotoMetric'))
    np.random.seed(5)
    out = stage(dict(img=[i.copy() for i in imgs], img_aug_matrix=mats.copy()))
    np.random.seed(5)
    ref = PhotoMetricDistortion()
    for view, img in enumerate(imgs):
        expected = ref.transform(dict(img=img.copy()))['img']
        assert out['img'][view].dtype == np.float32
        np.testing.assert_array_equal(out['img'][view], expected)
    np.testing.assert_array_equal(out['img_aug_matrix'], mats)
    # identical inputs, independent draws: the views come out different
    np.random.seed(1)
    same = stage(dict(img=[imgs[0].copy() for _ in range(6)]))['img']
    assert any(not np.array_equal(same[0], v) for v in same[1:])
    with pytest.raises(KeyError, match='list of views'):
        stage(dict(img=imgs[0]))


def test_official_optimiser_groups_and_static_loss_scale():
    """AdamW 2e-4 / wd 0.01; image backbone and deformable sampling offsets at lr x0.1, the
    rest at 2e-4; the GPU configs use AmpOptimWrapper with a static loss scale of 512 (the
    CPU variant the plain OptimWrapper with the same optimiser)."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config
    from mmengine.optim import build_optim_wrapper

    gpu = Config.fromfile(str(OFFICIAL))
    assert gpu.optim_wrapper.type == 'AmpOptimWrapper'
    assert gpu.optim_wrapper.loss_scale == 512.0  # a float: static in mmengine
    assert gpu.model.train_cfg is None
    cfg = Config.fromfile(str(OFFICIAL_CPU))
    model_cfg = copy.deepcopy(cfg.model)
    model_cfg.img_backbone.init_cfg = None
    model = MODELS.build(model_cfg)
    wrapper = build_optim_wrapper(model, cfg.optim_wrapper)
    assert type(wrapper).__name__ == 'OptimWrapper'
    assert type(wrapper.optimizer).__name__ == 'AdamW'
    lr_of = {}
    for group in wrapper.optimizer.param_groups:
        for p in group['params']:
            lr_of[id(p)] = group['lr']
    names = {id(p): n for n, p in model.named_parameters()}
    offsets = [n for n in names.values() if 'sampling_offsets' in n]
    assert offsets == ['bbox_head.layer.cross_attn.sampling_offsets.weight',
                       'bbox_head.layer.cross_attn.sampling_offsets.bias']
    for pid, lr in lr_of.items():
        n = names[pid]
        slow = n.startswith('img_backbone.') or 'sampling_offsets' in n
        assert lr == pytest.approx(2e-5 if slow else 2e-4), n
    assert wrapper.optimizer.defaults['weight_decay'] == 0.01
    assert wrapper.clip_grad_kwargs == dict(max_norm=35, norm_type=2)
    # the lifting and the head have the parameter counts of the authors' modules
    # (docs/reproduction.md: encoder 7,492,417; GaussianLSSHead 1,034,905)

    def trainable(module):
        return sum(p.numel() for p in module.parameters() if p.requires_grad)
    assert trainable(model.view_transform) == 7_492_417
    assert trainable(model.bbox_head) == 1_034_905


def test_official_model_trains_one_iteration_on_cpu_with_six_views(tiny_nuscenes_root):
    """The full-size model (ResNet-50 at 256x704, six views, 200 x 200 BEV, 900 queries)
    with random weights: one ``train_step`` (loss incl. denoising, backward, clipped AdamW
    step; fp32 OptimWrapper of the _cpu variant) on a sample of its own train pipeline."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate
    from mmengine.optim import build_optim_wrapper

    cfg = Config.fromfile(str(OFFICIAL_CPU))
    ds_cfg = copy.deepcopy(cfg.train_dataloader.dataset)
    ds_cfg.data_root = str(tiny_nuscenes_root) + '/'
    ds_cfg.ann_file = 'nuscenes_infos_train.pkl'
    dataset = DATASETS.build(ds_cfg)
    model_cfg = copy.deepcopy(cfg.model)
    model_cfg.img_backbone.init_cfg = None
    torch.manual_seed(0)
    np.random.seed(0)
    model = MODELS.build(model_cfg)
    model.init_weights()
    model.train()
    wrapper = build_optim_wrapper(model, cfg.optim_wrapper)
    data = pseudo_collate([dataset[0]])
    assert data['inputs']['img'][0].shape == (6, 3, 256, 704)
    before = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}
    log_vars = model.train_step(data, wrapper)
    assert torch.isfinite(log_vars['loss']), log_vars
    for key in ('loss_cls', 'loss_bbox', 'loss_cls_dn', 'loss_bbox_dn'):
        assert key in log_vars, sorted(log_vars)
    after = dict(model.named_parameters())
    still = {n for n, p in before.items() if torch.equal(p, after[n].detach())}
    # mmdet's ResNet starts its residual branches' last BN at weight 0 (zero_init_residual):
    # the BN biases before it get an exact zero gradient in the first step (AdamW keeps a zero
    # bias); every other parameter moves
    assert all(n.startswith('img_backbone.') and n.endswith('.bias') and
               ('.bn1.' in n or '.bn2.' in n) for n in still), sorted(still)[:8]


def test_lss_baseline_in_the_authors_detector_differs_only_in_the_view_transformer():
    """``lss_r50_256x704_official_nus.py``: everything but ``model.view_transform`` is the
    official config's; the LSS transformer keeps its grid, widths and post-render convs and
    builds in the detector (the detector's range check passes)."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    lss = Config.fromfile(str(REPO / 'configs' / 'detection' / 'lss_r50_256x704_official_nus.py'))
    glss = Config.fromfile(str(OFFICIAL))
    for key in ('img_backbone', 'img_neck', 'bbox_head', 'data_preprocessor'):
        assert lss.model[key] == glss.model[key], key
    for key in ('train_dataloader', 'optim_wrapper', 'param_scheduler', 'train_cfg'):
        assert lss[key] == glss[key], key
    vt, gvt = lss.model.view_transform, glss.model.view_transform
    assert vt.type == 'LSSBaselineTransform'
    for key in ('in_channels', 'out_channels', 'image_size', 'depth_range', 'num_depth_bins',
                'bev_range', 'bev_scales', 'mid_channels', 'num_res_blocks', 'bev_convs'):
        assert vt[key] == gvt[key], key
    model_cfg = copy.deepcopy(lss.model)
    model_cfg.img_backbone.init_cfg = None  # random: the nuImages weights are not fetched
    model = MODELS.build(model_cfg)
    assert type(model.view_transform).__name__ == 'LSSBaselineTransform'
    bev = model.view_transform.predict(torch.zeros(1, 1, 512, 2, 3))[1]
    assert bev.shape[2] == 256  # the context channels the head reads
