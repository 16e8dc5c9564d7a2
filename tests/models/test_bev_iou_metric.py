"""BEVIoUMetric on hand-made maps: split sums, visibility filtering, threshold max, distance."""
from __future__ import annotations

import pytest
import torch

from projects.GaussianLSS.gaussianlss.evaluation import BEVIoUMetric


def _sample(prob, gt, vis=None):
    prob, gt = torch.as_tensor(prob, dtype=torch.float32), torch.as_tensor(gt, dtype=torch.float32)
    vis = torch.zeros_like(gt, dtype=torch.long) if vis is None else torch.as_tensor(vis)
    h, w = gt.shape
    return dict(pred_bev=dict(seg=prob[None], groups=['vehicle'], map_layers=[]),
                gt_bev=dict(seg=gt[None], visibility=vis[None]),
                bev_target_groups=['vehicle'], bev_map_layers=[],
                bev_range=(-w / 2, -h / 2, w / 2, h / 2), bev_resolution=1.0)


def _run(metric, samples):
    metric.process(None, samples)
    return metric.compute_metrics(metric.results)


def test_iou_sums_over_the_split_not_per_sample():
    # sample A: 1 TP, 1 FP (IoU 0.5); sample B: 8 TP, 0 FP/FN (IoU 1.0)
    a = _sample([[0.9, 0.9, 0.1, 0.1]], [[1, 0, 0, 0]])
    b = _sample([[0.9] * 8], [[1] * 8])
    out = _run(BEVIoUMetric(), [a, b])
    assert out['vehicle/iou@0.50'] == pytest.approx(9 / 10)  # not (0.5 + 1) / 2
    assert out['vehicle/iou_max'] == pytest.approx(9 / 10)


def test_threshold_max_and_fixed_threshold():
    # probabilities 0.42 and 0.47 on gt pixels, 0.43 on a background pixel
    s = _sample([[0.42, 0.47, 0.43, 0.0]], [[1, 1, 0, 0]])
    out = _run(BEVIoUMetric(), [s])
    assert out['vehicle/iou@0.40'] == pytest.approx(2 / 3)   # 2 TP, 1 FP
    assert out['vehicle/iou@0.45'] == pytest.approx(1 / 2)   # 1 TP, 1 FN
    assert out['vehicle/iou@0.50'] == pytest.approx(0.0)
    assert out['vehicle/iou_max'] == pytest.approx(2 / 3)
    assert out['vehicle/iou_max_thr'] == pytest.approx(0.40)


def test_visibility_filtering_drops_low_visibility_objects_in_pred_and_gt():
    # pixel 0: visible object, predicted; pixel 1: low-visibility object, missed;
    # pixel 2: background predicted positive (FP, kept by the filter);
    prob = [[0.9, 0.1, 0.8, 0.9]]
    gt = [[1, 1, 0, 1]]
    vis = [[3, 1, 0, 1]]  # pixel 3: low-visibility object that was predicted
    no_filter = _run(BEVIoUMetric(), [_sample(prob, gt, vis)])
    assert no_filter['vehicle/iou@0.50'] == pytest.approx(2 / 4)  # TP 0,3; FN 1; FP 2
    filt = _run(BEVIoUMetric(min_visibility=2), [_sample(prob, gt, vis)])
    assert filt['vehicle/iou@0.50'] == pytest.approx(1 / 2)  # TP 0; FP 2; pixels 1, 3 gone


def test_distance_and_errors():
    # 1 x 4 grid from x=-2..2 at 1 m: pixel centres at |x| = 1.5, 0.5, 0.5, 1.5
    s = _sample([[0.9, 0.9, 0.1, 0.9]], [[1, 0, 1, 0]])
    out = _run(BEVIoUMetric(distances=(1.0, )), [s])
    assert out['vehicle/iou@0.50'] == pytest.approx(1 / 4)
    assert out['vehicle/iou@0.50_beyond1m'] == pytest.approx(1 / 2)  # pixels 0 (TP), 3 (FP)
    with pytest.raises(ValueError, match='thresholds'):
        BEVIoUMetric(thresholds=(0.0, 0.5))
    with pytest.raises(KeyError, match='pred_bev'):
        BEVIoUMetric().process(None, [dict(gt_bev={})])
    with pytest.raises(ValueError, match='no class'):
        BEVIoUMetric().compute_metrics([])


def test_visibility_filtering_per_group():
    """min_visibility={'pedestrian': 2}: the pedestrian IoU is the filtered one, the vehicle
    IoU the unfiltered one, from the same maps; a key naming no evaluated class is an error."""
    prob = torch.tensor([[0.9, 0.1, 0.8, 0.9]])
    gt = torch.tensor([[1.0, 1, 0, 1]])
    vis = torch.tensor([[3, 1, 0, 1]])
    sample = dict(pred_bev=dict(seg=torch.stack([prob, prob]), groups=['vehicle', 'pedestrian'],
                                map_layers=[]),
                  gt_bev=dict(seg=torch.stack([gt, gt]), visibility=torch.stack([vis, vis])),
                  bev_target_groups=['vehicle', 'pedestrian'], bev_map_layers=[])
    out = _run(BEVIoUMetric(classes=['vehicle', 'pedestrian'],
                            min_visibility={'pedestrian': 2}), [sample])
    assert out['vehicle/iou@0.50'] == pytest.approx(2 / 4)
    assert out['pedestrian/iou@0.50'] == pytest.approx(1 / 2)
    with pytest.raises(ValueError, match="min_visibility names group 'bus'"):
        BEVIoUMetric(classes=['vehicle'], min_visibility={'bus': 2})
