"""The evaluation oracle: the held-out samples' own ground-truth boxes, taken through the BEVDet
quickstart config's dataset and test pipeline and fed as predictions to its
``GaussianLSSNuScenesMetric``, score AP 1 for every class that has boxes, with zero
translation, scale, orientation and velocity errors. A yaw, size order or frame that the
dataset and the metric disagree on shows up here (the devkit reads the ground truth from the
nuScenes tables, not from our info files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
PREFIX = 'NuScenes metric/pred_instances_3d_NuScenes/'


def test_ground_truth_as_predictions_scores_ap_1(tiny_nuscenes_root, tmp_path):
    from mmdet3d.registry import DATASETS, METRICS
    from mmengine.config import Config

    cfg = Config.fromfile(str(REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'))
    root = str(tiny_nuscenes_root) + '/'
    ds_cfg = cfg.test_dataloader.dataset
    ds_cfg.data_root = root
    ds_cfg.with_ann_in_test = True
    ds_cfg.keep_empty_boxes = False  # the devkit does not evaluate boxes without points
    pipeline = [dict(t) for t in ds_cfg.pipeline]
    pipeline.insert(1, dict(type='LoadGaussianLSSAnnotations3D'))
    pipeline[-1] = dict(pipeline[-1], keys=['img', 'gt_bboxes_3d', 'gt_labels_3d'])
    ds_cfg.pipeline = pipeline
    dataset = DATASETS.build(ds_cfg)
    metric = METRICS.build(dict(cfg.test_evaluator, data_root=root,
                                ann_file=root + 'nuscenes_infos_val.pkl',
                                jsonfile_prefix=str(tmp_path / 'results')))
    metric.dataset_meta = dataset.metainfo
    classes = list(dataset.metainfo['classes'])
    class_range = metric.eval_detection_configs.class_range
    with_boxes = set()
    for i in range(len(dataset)):
        sample = dataset[i]['data_samples']
        gt = sample.gt_instances_3d
        keep = gt.labels_3d >= 0
        boxes, labels = gt.bboxes_3d[keep], gt.labels_3d[keep]
        dist = torch.linalg.norm(boxes.gravity_center[:, :2], dim=1)
        for label, d in zip(labels.tolist(), dist.tolist()):
            if d < class_range[classes[label]] - 1.0:  # clear of the range edge (ego frame)
                with_boxes.add(classes[label])
        metric.process({}, [dict(
            pred_instances_3d=dict(bboxes_3d=boxes, scores_3d=torch.ones(len(labels)),
                                   labels_3d=labels),
            pred_instances=dict(), sample_idx=sample.metainfo['sample_idx'])])
    out = metric.evaluate(len(dataset))
    assert {'car', 'pedestrian'} <= with_boxes, with_boxes
    for name in sorted(with_boxes):
        ap = out[PREFIX + f'{name}_AP_dist_0.5']
        assert ap > 0.999, (name, ap)
        for err in ('trans', 'scale', 'orient'):
            value = out[PREFIX + f'{name}_{err}_err']
            assert np.isnan(value) or value < 1e-3, (name, err, value)
    assert out[PREFIX + 'car_vel_err'] < 1e-3
