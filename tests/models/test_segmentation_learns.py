"""The all-classes segmentation model learns every one of its tasks: trained on one fixed
keyframe with its config's own augmentation, it paints the frame's vehicles, pedestrians and
four map layers back on new draws of the same augmentation.

The frame is val keyframe 1 of the tiny synthetic set: the one with a pedestrian crossing and
the most visible pedestrians (33 pixels of visibility >= 2 at 0.5 m). Every step draws a new
image and BEV augmentation (resize/crop/rotation, BEV rotation and flips), so a target that
does not follow the augmentation, a channel read from the wrong group or layer, or a
visibility rule applied to the wrong group leaves its class far below the bounds.

The criteria are on the decoded probabilities, through the config's own ``BEVIoUMetric``:
the best-threshold IoU of each class. Pedestrians are one to three pixels wide on this grid
and take longer than the test's budget to segment at IoU 0.5, so for them the criterion is
the ratio of the mean probability on their visible pixels to the mean on the background.
Calibration (300 steps, AMD EPYC, one thread, load ~6): vehicle 0.36, drivable area 0.95,
pedestrian crossing 0.81, walkway 0.76 IoU at 0.5; pedestrian ratio 7.7; with the AVX2
kernels (idle) best-threshold IoUs 0.30 / 0.96 / 0.76 / 0.83. With the targets mirrored
left-right (a target that does not follow the frame) the same run gives 0.16 / 0.65 / 0.39 /
0.14: the bounds lie between the two, about 0.75x the correct run and 1.4x the mirrored one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'configs' / 'quickstart' / 'gaussianlss_all_classes_quickstart_cpu.py'
FRAME = 1  # of nuscenes_infos_val.pkl
STEPS = 300
EVAL_DRAWS = 4
MIN_IOU = {'vehicle': 0.22, 'drivable_area': 0.8, 'ped_crossing': 0.55, 'walkway': 0.45,
           'divider': 0.15}
MIN_PEDESTRIAN_RATIO = 3.0


def _cfg(root: Path):
    from mmengine.config import Config

    cfg = Config.fromfile(str(CONFIG))
    ds = cfg.train_dataloader.dataset
    ds.data_root = str(root) + '/'
    ds.ann_file = 'nuscenes_infos_val.pkl'
    for stage in ds.pipeline:
        if 'data_root' in stage:  # GaussianLSSMapLayers reads the map files itself
            stage.data_root = ds.data_root
    return cfg


@pytest.mark.slow
def test_all_classes_model_memorises_its_augmented_training_frame(tiny_nuscenes_root):
    from mmdet3d.registry import DATASETS, METRICS, MODELS
    from mmengine.dataset import pseudo_collate
    from mmengine.optim import build_optim_wrapper

    cfg = _cfg(tiny_nuscenes_root)
    torch.manual_seed(0)
    np.random.seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    dataset = DATASETS.build(cfg.train_dataloader.dataset)
    optim = build_optim_wrapper(model, cfg.optim_wrapper)
    base = [g['lr'] for g in optim.param_groups]

    def batch(training: bool):
        return model.data_preprocessor(pseudo_collate([dataset[FRAME]]), training=training)

    model.train()
    for step in range(STEPS):
        for g, lr in zip(optim.param_groups, base):  # short warm-up, then constant
            g['lr'] = lr * min(1.0, (step + 1) / 20)
        losses = model(**batch(True), mode='loss')
        optim.update_params(sum(v for k, v in losses.items() if 'loss' in k))

    metric = METRICS.build(cfg.val_evaluator)
    model.eval()
    on, off = [], []
    for _ in range(EVAL_DRAWS):
        with torch.no_grad():
            out = model(**batch(False), mode='predict')
        metric.process({}, [o.to_dict() for o in out])
        for o in out:
            names = list(o.metainfo['bev_target_groups'])
            prob = o.pred_bev.seg[list(o.pred_bev.groups).index('pedestrian')]
            target = o.gt_bev.seg[names.index('pedestrian')].bool()
            visible = target & (o.gt_bev.visibility[names.index('pedestrian')] >= 2)
            on.append(prob[visible])
            off.append(prob[~target])
    ious = metric.compute_metrics(metric.results)
    got = {c: round(ious[f'{c}/iou_max'], 3) for c in MIN_IOU}
    low = {c: v for c, v in got.items() if v < MIN_IOU[c]}
    assert not low, f'IoU below the bounds {MIN_IOU}: {low} (all: {got})'
    on, off = torch.cat(on), torch.cat(off)
    assert on.numel() >= 20, f'only {on.numel()} visible pedestrian pixels: too few to judge'
    ratio = float(on.mean() / off.mean())
    assert ratio >= MIN_PEDESTRIAN_RATIO, (
        f'pedestrian probability on their pixels / background = {ratio:.2f} < '
        f'{MIN_PEDESTRIAN_RATIO} (IoUs {got})')
