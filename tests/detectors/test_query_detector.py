"""BEVFormer-style query detector on the tiny synthetic nuScenes: each view transformer trains
(forward/backward) and predicts 9-dim LiDAR boxes in range; tools/train.py + tools/test.py
print the devkit's NDS/mAP and write a valid results_nusc.json; the detection configs build.

``tiny_nuscenes_root`` (the tiny synthetic set with its info files, made once per session) comes
from tests/conftest.py."""
from __future__ import annotations

import copy
import glob
import json
import pickle
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'configs' / 'quickstart' / 'bevformer_quickstart_cpu.py'
VIEW_TRANSFORMS = ('GaussianLSSTransform', 'LSSBaselineTransform')


def _options(root: Path, work: Path) -> dict:
    """Config overrides (the --cfg-options of the tools) for the tiny set, in-process loading."""
    r = str(root) + '/'
    opts = {'train_dataloader.dataset.data_root': r, 'val_dataloader.dataset.data_root': r,
            'test_dataloader.dataset.data_root': r}
    for split in ('train', 'val', 'test'):
        opts[f'{split}_dataloader.num_workers'] = 0
        opts[f'{split}_dataloader.persistent_workers'] = False
    for ev in ('val_evaluator', 'test_evaluator'):
        opts[f'{ev}.data_root'] = r
        opts[f'{ev}.ann_file'] = r + 'nuscenes_infos_val.pkl'
        opts[f'{ev}.jsonfile_prefix'] = str(work / 'results')
    return opts


def _cfg(root: Path, work: Path, view_transform: str = 'GaussianLSSTransform'):
    from mmengine.config import Config

    cfg = Config.fromfile(str(CONFIG))
    # exactly what `--cfg-options model.view_transform.type=...` does
    cfg.merge_from_dict({**_options(root, work), 'model.view_transform.type': view_transform})
    return cfg


def _batch(cfg, split: str, n: int) -> dict:
    from mmdet3d.registry import DATASETS
    from mmengine.dataset import pseudo_collate

    ds = DATASETS.build(copy.deepcopy(cfg[f'{split}_dataloader'].dataset))
    return pseudo_collate([ds[i] for i in range(n)])


@pytest.mark.parametrize('view_transform', VIEW_TRANSFORMS)
def test_forward_backward_and_predict(tiny_nuscenes_root, tmp_path, view_transform):
    from mmdet3d.registry import MODELS
    from mmdet3d.structures import LiDARInstance3DBoxes

    torch.manual_seed(0)
    cfg = _cfg(tiny_nuscenes_root, tmp_path, view_transform)
    model = MODELS.build(cfg.model)
    model.init_weights()
    assert type(model).__name__ == 'GaussianLSSBEVFormerDet'
    assert type(model.view_transform).__name__ == view_transform
    head = model.bbox_head
    assert type(head).__name__ == 'GaussianLSSBEVQueryHead'
    assert head.num_query == 100 and head.num_layers == 2

    model.train()
    data = model.data_preprocessor(_batch(cfg, 'train', 2), training=True)
    assert all(len(s.gt_instances_3d) > 0 for s in data['data_samples'])
    losses = model(**data, mode='loss')
    for key in ('loss_cls', 'loss_bbox', 'd0.loss_cls', 'd0.loss_bbox'):
        assert torch.isfinite(losses[key]) and losses[key] > 0, (key, losses[key])
    total = sum(v for k, v in losses.items() if 'loss' in k)
    total.backward()

    def grad_sum(module):
        return sum(p.grad.abs().sum().item() for p in module.parameters() if p.grad is not None)

    assert grad_sum(model.view_transform) > 0, 'no gradient reached the view transformer'
    assert grad_sum(model.img_backbone) > 0
    assert head.query_embedding.weight.grad.abs().sum() > 0

    model.eval()
    data = model.data_preprocessor(_batch(cfg, 'test', 2), training=False)
    with torch.no_grad():
        results = model(**data, mode='predict')
    assert len(results) == 2
    rng = torch.tensor(head.bbox_coder.post_center_range)
    for res in results:
        pred = res.pred_instances_3d
        boxes = pred.bboxes_3d
        assert isinstance(boxes, LiDARInstance3DBoxes) and boxes.tensor.shape[1] == 9
        n = len(boxes)
        assert 0 < n <= 300  # the quickstart keeps the top 300 without a score threshold
        assert pred.scores_3d.shape == (n, ) and pred.labels_3d.shape == (n, )
        assert torch.isfinite(boxes.tensor).all() and (boxes.dims > 0).all()
        centre = boxes.gravity_center
        assert ((centre >= rng[:3]) & (centre <= rng[3:])).all()
        # test-time data is not BEV-augmented, so the centres stay in the BEV range
        assert (centre[:, :2].abs() <= 51.2 + 1e-3).all()
        assert ((pred.labels_3d >= 0) & (pred.labels_3d < 10)).all()


def test_head_defaults_come_from_the_view_transformer():
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    cfg = Config.fromfile(str(CONFIG))
    m = copy.deepcopy(cfg.model)
    m.bev_backbone = None
    m.bev_neck = None
    head = dict(m.bbox_head)
    del head['in_channels'], head['point_cloud_range']
    m.bbox_head = head
    model = MODELS.build(m)
    vt = model.view_transform
    assert model.bbox_head.in_channels == vt.out_channels
    pcr = model.bbox_head.point_cloud_range
    assert (pcr[0], pcr[1], pcr[3], pcr[4]) == tuple(vt.bev_range)
    m.bbox_head = dict(head, point_cloud_range=[-50.0, -50.0, -5.0, 50.0, 50.0, 3.0])
    with pytest.raises(ValueError, match='bev_range'):
        MODELS.build(m)


@pytest.mark.slow
def test_train_and_test_tools_print_nds_and_write_valid_submission(tiny_nuscenes_root, tmp_path,
                                                                   capfd):
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.detection.constants import DETECTION_NAMES
    from nuscenes.eval.detection.data_classes import DetectionBox

    from tools import test as test_tool
    from tools import train as train_tool
    work = tmp_path / 'work'
    opts = {**_options(tiny_nuscenes_root, work), 'train_cfg.max_epochs': 2,
            'train_cfg.val_interval': 2, 'default_hooks.checkpoint.interval': 2,
            'default_hooks.logger.interval': 1, 'param_scheduler.0.end': 2}
    argv_opts = [f'{k}={v}' for k, v in opts.items()]
    runner = train_tool.main([str(CONFIG), '--work-dir', str(work), '--cfg-options',
                              *argv_opts])
    losses = runner.message_hub.get_scalar('train/loss').data[0]
    assert len(losses) == 4 and all(torch.isfinite(torch.tensor(losses)))
    ckpt = work / 'epoch_2.pth'
    assert ckpt.is_file()

    test_work = tmp_path / 'test'
    test_opts = [o for o in argv_opts if 'jsonfile_prefix' not in o]
    test_opts += [f'test_evaluator.jsonfile_prefix={test_work / "results"}']
    capfd.readouterr()
    metrics = test_tool.main([str(CONFIG), str(ckpt), '--work-dir', str(test_work),
                              '--out-json', str(tmp_path / 'm.json'), '--cfg-options',
                              *test_opts])
    printed = capfd.readouterr().out
    assert 'NDS:' in printed and 'mAP:' in printed
    prefix = 'NuScenes metric/pred_instances_3d_NuScenes/'
    for key in ('NDS', 'mAP'):
        assert 0.0 <= metrics[prefix + key] <= 1.0
    assert json.loads((tmp_path / 'm.json').read_text())[prefix + 'NDS'] == metrics[prefix + 'NDS']

    result = test_work / 'results' / 'pred_instances_3d' / 'results_nusc.json'
    assert result.is_file()
    boxes, meta = load_prediction(str(result), 500, DetectionBox, verbose=False)
    assert meta['use_camera'] and not meta['use_lidar']
    with open(tiny_nuscenes_root / 'nuscenes_infos_val.pkl', 'rb') as f:
        val_tokens = {info['token'] for info in pickle.load(f)['data_list']}
    assert set(boxes.sample_tokens) == val_tokens
    n = 0
    for token in boxes.sample_tokens:
        for box in boxes[token]:
            n += 1
            assert box.detection_name in DETECTION_NAMES
            assert len(box.translation) == 3 and len(box.size) == 3
            assert len(box.rotation) == 4 and len(box.velocity) == 2
            assert min(box.size) > 0
    assert n > 0


DET_CONFIGS = sorted(glob.glob(str(REPO / 'configs' / 'detection' / '*bevformer*.py'))) + \
    [str(CONFIG)]


@pytest.mark.parametrize('path', DET_CONFIGS, ids=lambda p: Path(p).stem)
def test_query_detection_configs(path):
    """Each config builds the query detector (BEV range check), evaluates with NuScenesMetric
    into its own work dir on the file it tests, and swaps the view transformer with one
    option."""
    from mmdet3d.registry import MODELS
    from mmengine.config import Config

    cfg = Config.fromfile(path)
    model = MODELS.build(cfg.model)
    assert type(model).__name__ == 'GaussianLSSBEVFormerDet'
    assert type(model.bbox_head).__name__ == 'GaussianLSSBEVQueryHead'
    assert model.bbox_head.bbox_coder.max_num == 300
    assert list(cfg.train_dataloader.dataset.metainfo.classes) == [
        'car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle', 'motorcycle',
        'pedestrian', 'traffic_cone', 'barrier']
    ev = cfg.test_evaluator
    assert ev['type'] == 'GaussianLSSNuScenesMetric'
    assert ev['jsonfile_prefix'] is None  # GaussianLSSResultsDirHook fills it
    assert ev['ann_file'] == cfg.test_dataloader.dataset.data_root + \
        cfg.test_dataloader.dataset.ann_file
    if 'quickstart' not in path:
        head = model.bbox_head
        assert (head.num_query, head.num_layers, head.embed_dims) == (900, 6, 256)
        assert head.bbox_coder.score_threshold == 0.05
    other = ('LSSBaselineTransform' if type(model.view_transform).__name__ ==
             'GaussianLSSTransform' else 'GaussianLSSTransform')
    cfg.merge_from_dict({'model.view_transform.type': other})
    assert type(MODELS.build(cfg.model).view_transform).__name__ == other
