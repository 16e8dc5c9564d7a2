"""GaussianLSSBEVDet: BEV frame of CenterHead targets/decoding, forward/backward and predict
with each view transformer on the tiny synthetic set, the joint segmentation branch, the
un-augmentation of predictions, the grid checks and the detection configs."""
from __future__ import annotations

import glob
import math
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
CPU_CONFIG = REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'
VIEW_TRANSFORMS = ('GaussianLSSTransform', 'LSSBaselineTransform')


def _cfg(view_transform: str = 'GaussianLSSTransform', root: Path | None = None):
    from mmengine.config import Config

    cfg = Config.fromfile(str(CPU_CONFIG))
    # the one-line swap the docs promise
    cfg.merge_from_dict({'model.view_transform.type': view_transform})
    if root is not None:
        for split in ('train', 'val', 'test'):
            cfg[f'{split}_dataloader'].dataset.data_root = str(root) + '/'
    return cfg


def _build_model(cfg):
    from mmdet3d.registry import MODELS

    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    return model


def _dataset(cfg, split: str):
    from mmdet3d.registry import DATASETS

    return DATASETS.build(cfg[f'{split}_dataloader'].dataset)


def _batch(model, dataset, indices, training: bool):
    from mmengine.dataset import pseudo_collate

    return model.data_preprocessor(pseudo_collate([dataset[i] for i in indices]),
                                   training=training)


# -- BEV frame of the head ----------------------------------------------------------------------
def test_center_head_heatmap_peak_and_decoding_follow_the_bev_frame():
    """A box at (x, y) peaks at row floor((y - y0) / res), column floor((x - x0) / res) — the
    pixel of the BEV segmentation targets — and a perfect prediction there decodes back to the
    box (centre, size, yaw, velocity)."""
    from mmdet3d.structures import LiDARInstance3DBoxes
    from mmengine.structures import InstanceData

    from projects.GaussianLSS.gaussianlss.datasets.transforms import GaussianLSSBEVTargets

    cfg = _cfg()
    head = _build_model(cfg).bbox_head
    x0, y0 = cfg.bev_range[0], cfg.bev_range[1]
    res = cfg.voxel_size[0]
    # car (label 0 -> task 0); x and y differ so a transposed layout would show
    box = torch.tensor([[13.3, -27.9, -1.2, 4.6, 1.9, 1.6, 0.7, 2.5, -1.5]])
    gt = InstanceData(bboxes_3d=LiDARInstance3DBoxes(box, box_dim=9),
                      labels_3d=torch.tensor([0]))
    heatmaps, anno_boxes, inds, masks = head.get_targets_single(gt)
    hm = heatmaps[0][0]
    row, col = divmod(int(hm.argmax()), hm.shape[1])
    assert hm.shape == (64, 64)
    assert (row, col) == (math.floor((-27.9 - y0) / res), math.floor((13.3 - x0) / res))
    assert hm[row, col] == 1.0
    assert int(inds[0][0]) == row * hm.shape[1] + col and int(masks[0][0]) == 1
    frac = torch.tensor([(13.3 - x0) / res - col, (-27.9 - y0) / res - row])
    torch.testing.assert_close(anno_boxes[0][0, :2], frac.float(), atol=1e-5, rtol=0)

    targets = GaussianLSSBEVTargets(bev_range=cfg.bev_range, resolution=res)(dict(
        gt_bboxes_3d=LiDARInstance3DBoxes(box, box_dim=9), gt_labels_3d=np.array([0]),
        gt_visibility=np.array([4]), gt_category_names=np.array(['vehicle.car'])))
    center = targets['gt_bev_center'][0]
    assert np.unravel_index(np.argmax(center), center.shape) == (row, col)

    # a perfect prediction at that pixel decodes to the box
    h, w = hm.shape
    preds = []
    for task_id, n_cls in enumerate(head.num_classes):
        p = dict(heatmap=torch.full((1, n_cls, h, w), -20.0), reg=torch.zeros(1, 2, h, w),
                 height=torch.zeros(1, 1, h, w), dim=torch.zeros(1, 3, h, w),
                 rot=torch.zeros(1, 2, h, w), vel=torch.zeros(1, 2, h, w))
        if task_id == 0:
            p['heatmap'][0, 0, row, col] = 20.0
            p['reg'][0, :, row, col] = frac
            p['height'][0, 0, row, col] = -1.2 + 1.6 / 2  # gravity centre z
            p['dim'][0, :, row, col] = torch.tensor([4.6, 1.9, 1.6]).log()
            p['rot'][0, :, row, col] = torch.tensor([math.sin(0.7), math.cos(0.7)])
            p['vel'][0, :, row, col] = torch.tensor([2.5, -1.5])
        preds.append([p])
    out = head.predict_by_feat(tuple(preds), [dict(box_type_3d=LiDARInstance3DBoxes)])[0]
    assert len(out.bboxes_3d) == 1 and int(out.labels_3d[0]) == 0
    torch.testing.assert_close(out.bboxes_3d.tensor, box, atol=1e-4, rtol=0)


def test_boxes_to_original_frame_inverts_the_bev_augmentation():
    from mmdet3d.structures import LiDARInstance3DBoxes

    from projects.GaussianLSS.gaussianlss.detectors.bev_detector import (
        boxes_to_original_frame)
    from projects.GaussianLSS.gaussianlss.geometry import bev_aug_matrix, transform_boxes_bev

    boxes = np.array([[10.0, 5.0, -1.0, 4.0, 2.0, 1.5, 0.3, 3.0, 1.0],
                      [-20.0, 30.0, 0.0, 0.7, 0.7, 1.8, -2.0, 0.0, -0.5]])
    m = bev_aug_matrix(rotation=0.35, scale=1.04, translation=(0.5, -0.2, 0.1), flip_x=True)
    aug = transform_boxes_bev(boxes, m)
    # velocities are rotated/flipped with the frame, not copied
    assert not np.allclose(aug[:, 7:9], boxes[:, 7:9])
    back = boxes_to_original_frame(LiDARInstance3DBoxes(torch.tensor(aug), box_dim=9), m)
    assert isinstance(back, LiDARInstance3DBoxes) and back.tensor.shape == (2, 9)
    np.testing.assert_allclose(back.tensor.numpy(), boxes, atol=1e-5)  # float32 boxes
    same = LiDARInstance3DBoxes(torch.tensor(boxes), box_dim=9)
    assert boxes_to_original_frame(same, np.eye(4)) is same


def test_bev_aug_rotates_gt_velocities():
    from mmdet3d.structures import LiDARInstance3DBoxes

    from projects.GaussianLSS.gaussianlss.datasets.transforms import GaussianLSSBEVAug

    box = torch.tensor([[10.0, 0.0, -1.0, 4.0, 2.0, 1.5, 0.0, 3.0, 0.0]])
    out = GaussianLSSBEVAug(rot_range=(math.pi / 2, math.pi / 2))(
        dict(gt_bboxes_3d=LiDARInstance3DBoxes(box, box_dim=9)))
    t = out['gt_bboxes_3d'].tensor[0]
    torch.testing.assert_close(t[[0, 1, 7, 8]], torch.tensor([0.0, 10.0, 0.0, 3.0]),
                               atol=1e-5, rtol=0)
    assert abs(float(t[6]) - math.pi / 2) < 1e-5


def test_head_grid_mismatch_raises():
    from mmdet3d.registry import MODELS

    cfg = _cfg()
    cfg.model.bbox_head.bbox_coder.voxel_size = [0.8, 0.8]
    cfg.model.bev_backbone = None
    cfg.model.bev_neck = None
    cfg.model.bbox_head.in_channels = cfg.channels
    with pytest.raises(ValueError, match='voxel_size'):
        MODELS.build(cfg.model)
    cfg = _cfg()
    cfg.model.train_cfg.point_cloud_range = [-40.0, -40.0, -5.0, 40.0, 40.0, 3.0]
    with pytest.raises(ValueError, match='point_cloud_range'):
        MODELS.build(cfg.model)


# -- the model on the tiny synthetic set ---------------------------------------------------------
@pytest.mark.parametrize('view_transform', VIEW_TRANSFORMS)
def test_forward_backward_and_predict(tiny_nuscenes_root, view_transform):
    from mmdet3d.structures import LiDARInstance3DBoxes

    cfg = _cfg(view_transform, tiny_nuscenes_root)
    model = _build_model(cfg)
    assert type(model.view_transform).__name__ == view_transform
    train_set = _dataset(cfg, 'train')
    data = _batch(model, train_set, [0, 1], training=True)
    for s in data['data_samples']:
        gt = s.gt_instances_3d
        assert gt.bboxes_3d.tensor.shape[1] == 9
        assert ((gt.labels_3d >= 0) & (gt.labels_3d < 10)).all()
        assert gt.bboxes_3d.in_range_bev([-51.2, -51.2, 51.2, 51.2]).all()
    assert sum(len(s.gt_instances_3d) for s in data['data_samples']) > 0
    model.train()
    losses = model(**data, mode='loss')
    heat = [k for k in losses if k.endswith('loss_heatmap')]
    assert len(heat) == 6 and all(torch.isfinite(v) for v in losses.values())
    total = sum(v for k, v in losses.items() if 'loss' in k)
    total.backward()
    for name, module in (('view_transform', model.view_transform),
                         ('img_backbone', model.img_backbone)):
        grads = [p.grad for p in module.parameters() if p.requires_grad]
        assert any(g is not None and g.abs().sum() > 0 for g in grads), f'no gradient in {name}'
        assert all(torch.isfinite(g).all() for g in grads if g is not None)

    val_set = _dataset(cfg, 'val')
    model.eval()
    with torch.no_grad():
        out = model(**_batch(model, val_set, [0, 1], training=False), mode='predict')
    lo = torch.tensor(cfg.model.test_cfg.post_center_limit_range[:3])
    hi = torch.tensor(cfg.model.test_cfg.post_center_limit_range[3:])
    for sample in out:
        pred = sample.pred_instances_3d
        assert isinstance(pred.bboxes_3d, LiDARInstance3DBoxes)
        t = pred.bboxes_3d.tensor
        assert t.shape[1] == 9 and len(t) > 0 and torch.isfinite(t).all()
        assert ((t[:, :3] >= lo) & (t[:, :3] <= hi)).all()
        assert (t[:, 3:6] > 0).all()
        assert len(pred.scores_3d) == len(t) == len(pred.labels_3d)
        assert ((pred.labels_3d >= 0) & (pred.labels_3d < 10)).all()
        assert len(t) <= 500  # the devkit's limit per sample
        assert 'pred_instances' in sample  # NuScenesMetric reads it


def test_joint_detection_and_segmentation(tiny_nuscenes_root):
    cfg = _cfg('GaussianLSSTransform', tiny_nuscenes_root)
    targets = dict(type='GaussianLSSBEVTargets', bev_range=cfg.bev_range,
                   resolution=cfg.voxel_size[0])
    for split, at in (('train', 4), ('val', 2)):
        pipe = cfg[f'{split}_dataloader'].dataset.pipeline
        if split == 'val':
            pipe.insert(1, dict(type='LoadGaussianLSSAnnotations3D'))
            cfg.val_dataloader.dataset.with_ann_in_test = True
            at = 4
        pipe.insert(at, targets)
    cfg.model.seg_head = dict(type='GaussianLSSBEVSegHead', in_channels=cfg.channels,
                              groups=('vehicle', ), head_channels=8)
    model = _build_model(cfg)
    data = _batch(model, _dataset(cfg, 'train'), [0], training=True)
    model.train()
    losses = model(**data, mode='loss')
    assert 'task0.loss_heatmap' in losses and 'loss_vehicle_seg' in losses
    sum(v for k, v in losses.items() if 'loss' in k).backward()
    model.eval()
    with torch.no_grad():
        out = model(**_batch(model, _dataset(cfg, 'val'), [0], training=False), mode='predict')
    assert out[0].pred_bev.seg.shape == (1, 64, 64)
    assert out[0].pred_instances_3d.bboxes_3d.tensor.shape[1] == 9


# -- configs ---------------------------------------------------------------------------------
DET_CONFIGS = sorted(glob.glob(str(REPO / 'configs' / 'detection' / '*bevdet*.py'))) + \
    [str(CPU_CONFIG)]


@pytest.mark.parametrize('path', DET_CONFIGS, ids=lambda p: Path(p).stem)
def test_detection_configs(path):
    """CenterHead tasks follow the dataset's class order, the model builds (grid checks), the
    metric is NuScenesMetric writing into the config's work dir, and the view transformer
    swaps with one option."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    cfg = Config.fromfile(path)
    classes = list(cfg.train_dataloader.dataset.metainfo.classes)
    flat = [c for t in cfg.model.bbox_head.tasks for c in t['class_names']]
    assert flat == classes, 'CenterHead labels must follow the dataset class order'
    assert [t['num_class'] for t in cfg.model.bbox_head.tasks] == \
        [len(t['class_names']) for t in cfg.model.bbox_head.tasks]
    assert len(cfg.model.test_cfg.min_radius) == len(cfg.model.bbox_head.tasks)
    assert len(cfg.model.bbox_head.tasks) * cfg.model.test_cfg.post_max_size <= 500
    model = MODELS.build(cfg.model)
    evaluators = cfg.test_evaluator if isinstance(cfg.test_evaluator, list) \
        else [cfg.test_evaluator]
    nus = [e for e in evaluators if e['type'] == 'GaussianLSSNuScenesMetric']
    assert len(nus) == 1
    # unset: GaussianLSSResultsDirHook puts the submission in the run's work dir
    assert nus[0]['jsonfile_prefix'] is None
    assert nus[0]['ann_file'] == cfg.test_dataloader.dataset.data_root + \
        cfg.test_dataloader.dataset.ann_file
    other = ('LSSBaselineTransform' if type(model.view_transform).__name__ ==
             'GaussianLSSTransform' else 'GaussianLSSTransform')
    cfg.merge_from_dict({'model.view_transform.type': other})
    assert type(MODELS.build(cfg.model).view_transform).__name__ == other
