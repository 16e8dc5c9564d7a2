"""Every detector learns: trained on a fixed small batch with its config's own augmentation, it
finds the batch's vehicles again, centres within one BEV cell and headings within 0.3 rad.

The batch is one keyframe of the tiny synthetic set. Every step draws a new augmentation of it
(the config's training pipeline: image resize/crop/rotation/flips, BEV rotation and scale), so
the model must learn the objects and not one picture of them. Every CHECK_EVERY steps from
FIRST_CHECK on, the check decodes the model's boxes on four new draws of the same augmentation
(the boxes come back in the sample's original frame, ``boxes_to_original_frame``) and compares
them with the original boxes of the vehicles within 30 m: a vehicle is found when the best
prediction of its class within one cell of its centre has its heading within 0.3 rad. The test
passes at the second of two consecutive checks where 0.75 of them are found and the loss is
below half its start, and fails when no two checks within the detector's step bound get there.

Why checks along the way and not one at the end: with a constant learning rate the found
fraction of a memorising detector swings between checks (the BEVDet one: 0.89, 0.82, 0.75,
0.64, 0.93 at 500-900 steps), so a single check at a fixed step sits near the threshold on
some CPUs. Two consecutive passes: a detector that has memorised the batch holds it, while
one that is still far from it can touch the threshold once. Stopping there also halves the
test's time. The step bounds are where the broken code still fails: with the BEV flips the
quickstart configs had before (x and y, p 0.5 each), which head vehicles wrongly (a mirrored
BEV reverses the traffic direction their headings are read from), the best checks within the
bounds found 0.60, 0.14 and 0.28 of them, never two in a row above 0.75; given more steps the
BEVDet one memorises even the flipped frames (0.82 at 1,200). Measured on this project's
2-core AMD EPYC (docs/benchmarks/detection_quickstart.md, section 3): the tests pass at 700,
800 and 800 steps.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / 'configs' / 'quickstart'
# detector -> (config, most training steps, lowest score counted)
DETECTORS = {
    'bevdet_centerhead': (QUICKSTART / 'bevdet_quickstart_cpu.py', 900, 0.2),
    'bevformer_query_head': (QUICKSTART / 'bevformer_quickstart_cpu.py', 1500, 0.1),
    'official_sparse_query_head': (QUICKSTART / 'official_quickstart_cpu.py', 1100, 0.1),
}
FIRST_CHECK = 300
CHECK_EVERY = 100
VEHICLES = ('car', 'truck', 'bus', 'trailer', 'construction_vehicle')
FRAMES = (0, )
EVAL_DRAWS = 4
MIN_FOUND = 0.75
MAX_YAW_ERR = 0.3
MAX_DIST = 30.0  # metres from the ego: farther vehicles are a few pixels at 96x256


def _cfg(path: Path, root: Path):
    from mmengine.config import Config

    cfg = Config.fromfile(str(path))
    for split in ('train', 'val', 'test'):
        cfg[f'{split}_dataloader'].dataset.data_root = str(root) + '/'
    return cfg


def _batch(model, dataset, training: bool):
    from mmengine.dataset import pseudo_collate

    return model.data_preprocessor(pseudo_collate([dataset[i] for i in FRAMES]),
                                   training=training)


def train_on_batch(cfg, max_steps: int, seed: int = 0):
    """Train the config's model with its optimiser (its learning rate, constant after a short
    warm-up) on new augmentation draws of FRAMES; every CHECK_EVERY steps from FIRST_CHECK on
    yield ``(step, model, dataset, loss_ratio)``, the loss of the last 20 steps over that of
    the first 10. The model is in train mode when the loop resumes."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.optim import build_optim_wrapper

    torch.manual_seed(seed)
    np.random.seed(seed)
    model = MODELS.build(cfg.model)
    model.init_weights()
    dataset = DATASETS.build(cfg.train_dataloader.dataset)
    optim = build_optim_wrapper(model, cfg.optim_wrapper)
    base = [g['lr'] for g in optim.param_groups]
    warmup = 20
    history = []
    for step in range(1, max_steps + 1):
        model.train()
        for g, lr in zip(optim.param_groups, base):
            g['lr'] = lr * min(1.0, step / warmup)
        losses = model(**_batch(model, dataset, training=True), mode='loss')
        loss = sum(v for k, v in losses.items() if 'loss' in k)
        optim.update_params(loss)
        history.append(float(loss.detach()))
        if step >= FIRST_CHECK and step % CHECK_EVERY == 0:
            yield step, model, dataset, float(np.mean(history[-20:]) / np.mean(history[:10]))


def found_vehicles(model, dataset, classes, cell: float, min_score: float,
                   max_dist: float = MAX_DIST) -> dict:
    """On EVAL_DRAWS new augmentation draws of FRAMES: the fraction of ground-truth vehicles
    within ``max_dist`` of the ego whose best prediction of their class within one BEV cell of
    their centre (score >= ``min_score``) has its heading within MAX_YAW_ERR, and the
    centre-only fraction."""
    from projects.GaussianLSS.gaussianlss.detectors.bev_detector import boxes_to_original_frame

    vehicle_labels = [classes.index(c) for c in VEHICLES]
    found = centred = total = 0
    yaw_errs = []
    model.eval()
    for _ in range(EVAL_DRAWS):
        data = _batch(model, dataset, training=False)
        with torch.no_grad():
            out = model(**data, mode='predict')
        for sample in out:
            gt = sample.gt_instances_3d
            keep = torch.isin(gt.labels_3d, torch.tensor(vehicle_labels))
            gt_boxes = boxes_to_original_frame(gt.bboxes_3d[keep],
                                               sample.metainfo['lidar_aug_matrix'])
            gt_labels = gt.labels_3d[keep]
            near_ego = torch.linalg.norm(gt_boxes.tensor[:, :2], dim=1) <= max_dist
            gt_boxes, gt_labels = gt_boxes[near_ego], gt_labels[near_ego]
            pred = sample.pred_instances_3d
            ok = pred.scores_3d >= min_score
            p_boxes, p_labels = pred.bboxes_3d.tensor[ok], pred.labels_3d[ok]
            p_scores = pred.scores_3d[ok]
            for box, label in zip(gt_boxes.tensor, gt_labels):
                total += 1
                near = (p_labels == label) & \
                    (torch.linalg.norm(p_boxes[:, :2] - box[:2], dim=1) < cell)
                if not near.any():
                    continue
                centred += 1
                best = p_boxes[near][p_scores[near].argmax()]
                err = abs((float(best[6] - box[6]) + math.pi) % (2 * math.pi) - math.pi)
                yaw_errs.append(err)
                found += err < MAX_YAW_ERR
    assert total >= 12, f'the batch has only {total} vehicles near the ego: too few to judge'
    return dict(found=found / total, centred=centred / total, total=total,
                median_yaw_err=float(np.median(yaw_errs)) if yaw_errs else float('nan'))


@pytest.mark.parametrize('name', list(DETECTORS))
def test_detector_memorises_its_augmented_training_batch(tiny_nuscenes_root, name):
    path, max_steps, min_score = DETECTORS[name]
    cfg = _cfg(path, tiny_nuscenes_root)
    pipeline = [t['type'] for t in cfg.train_dataloader.dataset.pipeline]
    assert 'GaussianLSSBEVAug' in pipeline and 'GaussianLSSImageAug' in pipeline
    checks, passed_before = [], False
    for step, model, dataset, loss_ratio in train_on_batch(cfg, max_steps):
        res = found_vehicles(model, dataset, list(cfg.class_names), float(cfg.voxel_size[0]),
                             min_score)
        checks.append(dict(step=step, loss_ratio=round(loss_ratio, 3), **res))
        passed = res['found'] >= MIN_FOUND and loss_ratio < 0.5
        if passed and passed_before:
            return
        passed_before = passed
    pytest.fail(f'{name}: no two consecutive checks within {max_steps} steps found {MIN_FOUND} '
                f'of the vehicles with a loss below half its start: {checks}')
