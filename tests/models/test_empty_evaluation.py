"""Evaluation without anything to evaluate (docs/reliability.md): a detector that predicts no
box (the nuScenes devkit itself stops on such a submission), an empty split, and the BEV
IoU of an empty split; and training/evaluation on samples without boxes."""
from __future__ import annotations

import copy
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
CLASSES = ['car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle', 'motorcycle',
           'pedestrian', 'traffic_cone', 'barrier']
META = dict(classes=CLASSES, version='v1.0-mini')


@pytest.fixture
def logged():
    """The messages mmengine's current logger emits during the test."""
    import logging

    from mmengine.logging import MMLogger

    messages: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    logger = MMLogger.get_current_instance()
    handler = Collect(level=logging.WARNING)
    logger.addHandler(handler)
    yield messages
    logger.removeHandler(handler)


def _metric(root: Path, tmp_path: Path, type_: str = 'GaussianLSSNuScenesMetric'):
    from mmdet3d.registry import METRICS

    metric = METRICS.build(dict(
        type=type_, data_root=str(root) + '/', ann_file=str(root / 'nuscenes_infos_val.pkl'),
        metric='bbox', jsonfile_prefix=str(tmp_path / 'results'),
        modality=dict(use_camera=True, use_lidar=False)))
    metric.dataset_meta = META
    return metric


def _predictions(root: Path, with_boxes: bool) -> list[dict]:
    """One prediction per val sample: none, or its ground-truth boxes."""
    from mmdet3d.structures import LiDARInstance3DBoxes

    out = []
    infos = pickle.loads((root / 'nuscenes_infos_val.pkl').read_bytes())['data_list']
    for i, info in enumerate(infos):
        inst = [x for x in info['instances'] if x['bbox_label_3d'] >= 0] if with_boxes else []
        boxes = torch.tensor([list(x['bbox_3d']) + list(x['velocity']) for x in inst],
                             dtype=torch.float32).reshape(-1, 9)
        out.append(dict(
            pred_instances_3d=dict(
                bboxes_3d=LiDARInstance3DBoxes(boxes, box_dim=9),
                scores_3d=torch.ones(len(inst)),
                labels_3d=torch.tensor([x['bbox_label_3d'] for x in inst], dtype=torch.long)),
            pred_instances=dict(), sample_idx=i))
    return out


def test_detection_metric_reports_nds_0_without_a_box(tiny_nuscenes_root, tmp_path, logged):
    metric = _metric(tiny_nuscenes_root, tmp_path)
    metric.process({}, _predictions(tiny_nuscenes_root, with_boxes=False))
    empty = metric.evaluate(3)
    assert any('has no box in any of its 3 samples' in m for m in logged)
    prefix = 'NuScenes metric/pred_instances_3d_NuScenes'
    assert empty[f'{prefix}/NDS'] == 0.0 and empty[f'{prefix}/mAP'] == 0.0
    assert empty[f'{prefix}/mATE'] == 1.0 and empty[f'{prefix}/car_AP_dist_0.5'] == 0.0
    assert np.isnan(empty[f'{prefix}/traffic_cone_attr_err'])
    # the submission is still written
    assert (tmp_path / 'results' / 'pred_instances_3d' / 'results_nusc.json').is_file()
    # the same metric names as the devkit's evaluation of a real submission
    metric = _metric(tiny_nuscenes_root, tmp_path / 'gt')
    metric.process({}, _predictions(tiny_nuscenes_root, with_boxes=True))
    real = metric.evaluate(3)
    assert set(real) == set(empty)
    assert real[f'{prefix}/NDS'] > 0.3 and real[f'{prefix}/mAP'] > 0.3  # ground truth


def test_detection_metric_of_an_empty_split(tiny_nuscenes_root, tmp_path, logged):
    metric = _metric(tiny_nuscenes_root, tmp_path)
    out = metric.evaluate(1)
    assert any('no sample was evaluated' in m for m in logged)
    assert out['NuScenes metric/pred_instances_3d_NuScenes/NDS'] == 0.0


def test_mmdet3d_metric_alone_crashes_without_a_box(tiny_nuscenes_root, tmp_path):
    """Why the detection configs use the subclass (fails once mmdet3d/the devkit copes)."""
    metric = _metric(tiny_nuscenes_root, tmp_path, 'NuScenesMetric')
    metric.process({}, _predictions(tiny_nuscenes_root, with_boxes=False))
    with pytest.raises(Exception, match='Invalid box type: None'):
        metric.evaluate(3)


def test_detection_configs_use_the_subclass():
    for path in [*(REPO / 'configs' / 'detection').glob('*.py'),
                 *(REPO / 'configs' / 'quickstart').glob('*det*.py'),
                 REPO / 'configs' / 'quickstart' / 'bevformer_quickstart_cpu.py',
                 REPO / 'configs' / 'quickstart' / 'official_quickstart_cpu.py']:
        cfg = Config.fromfile(str(path))
        evaluators = cfg.val_evaluator if isinstance(cfg.val_evaluator, list) \
            else [cfg.val_evaluator]
        types = [e['type'] for e in evaluators]
        assert 'GaussianLSSNuScenesMetric' in types and 'NuScenesMetric' not in types, path


def test_bev_iou_of_an_empty_split(logged):
    from mmdet3d.registry import METRICS

    metric = METRICS.build(dict(type='BEVIoUMetric', classes=['vehicle', 'pedestrian']))
    out = metric.evaluate(1)
    assert any('no sample was evaluated' in m for m in logged)
    assert out['vehicle/iou_max'] == 0.0 and out['mean/iou_max'] == 0.0
    # nothing evaluated although samples came: a config error, still an error
    metric = METRICS.build(dict(type='BEVIoUMetric', classes=['vehicle']))
    with pytest.raises(ValueError, match='no class was evaluated'):
        metric.compute_metrics([{}])


# -- samples without boxes ------------------------------------------------------------------
@pytest.mark.parametrize('config', ['gaussianlss_quickstart_cpu.py', 'bevdet_quickstart_cpu.py',
                                    'bevformer_quickstart_cpu.py',
                                    'official_quickstart_cpu.py'])
def test_train_and_predict_on_samples_without_boxes(config, tiny_nuscenes_root, tmp_path):
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.dataset import pseudo_collate

    root = Path(shutil.copytree(tiny_nuscenes_root, tmp_path / 'nus'))
    for name in ('nuscenes_infos_train.pkl', 'nuscenes_infos_val.pkl'):
        data = pickle.loads((root / name).read_bytes())
        for info in data['data_list']:
            info['instances'], info['cam_instances'] = [], {}
        (root / name).write_bytes(pickle.dumps(data))
    cfg = Config.fromfile(str(REPO / 'configs' / 'quickstart' / config))
    datasets = {}
    for split in ('train', 'val'):
        ds_cfg = copy.deepcopy(cfg[f'{split}_dataloader'].dataset)
        ds_cfg.data_root = str(root) + '/'
        datasets[split] = DATASETS.build(ds_cfg)
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    model.train()
    batch = model.data_preprocessor(pseudo_collate([datasets['train'][0],
                                                    datasets['train'][1]]), True)
    loss, log_vars = model.parse_losses(model(**batch, mode='loss'))
    assert torch.isfinite(loss), log_vars
    loss.backward()
    model.eval()
    with torch.no_grad():
        out = model(**model.data_preprocessor(pseudo_collate([datasets['val'][0]]), False),
                    mode='predict')
    assert len(out) == 1
    if 'pred_bev' in out[0]:  # segmentation: the metric counts the empty ground truth
        from mmdet3d.registry import METRICS
        metric = METRICS.build(cfg.val_evaluator)
        metric.process({}, [o.to_dict() for o in out])
        assert metric.compute_metrics(metric.results)['vehicle/iou_max'] == 0.0
    else:
        assert 'bboxes_3d' in out[0].pred_instances_3d
