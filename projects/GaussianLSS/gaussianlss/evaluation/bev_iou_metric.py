"""BEV segmentation IoU over a whole split, as the GaussianLSS/CVT evaluation computes it.

For a class c and threshold t the metric sums, over every BEV pixel p of every sample of the
split that counts (mask ``m_p``),

.. math::

    TP = \\sum_p m_p [s_p \\ge t] y_p,\\quad FP = \\sum_p m_p [s_p \\ge t] (1 - y_p),\\quad
    FN = \\sum_p m_p [s_p < t] y_p,\\qquad IoU_t = \\frac{TP}{TP + FP + FN}

(``s`` the predicted probability, ``y`` the binary ground truth), so large and small samples
weigh by their pixels, not equally. ``iou_max`` is the official number: the maximum of
``IoU_t`` over ``thresholds`` (0.40, 0.45, 0.50). With visibility filtering
(``min_visibility=2``) the pixels of objects whose nuScenes visibility token is below 2 are
left out of both prediction and ground truth (``m_p = 0``); background pixels and map layers
are never filtered. With ``distances`` the same sums are also taken over the pixels whose
centre lies at least ``d`` metres from the ego (the LiDAR origin).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from mmdet3d.registry import METRICS
from mmengine.evaluator import BaseMetric
from mmengine.logging import MMLogger

from ..geometry import bev_pixel_centers
from ..losses import check_min_visibility, min_visibility_for, visibility_valid_mask

__all__ = ['BEVIoUMetric', 'bev_confusion_counts']


def bev_confusion_counts(prob: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                         thresholds: Sequence[float]) -> np.ndarray:
    """TP, FP, FN of one (H, W) map at each threshold.

    Args:
        prob: (H, W) predicted probability in [0, 1].
        target: (H, W) ground truth, > 0.5 is positive.
        valid: (H, W) bool, pixels that count.
        thresholds: T thresholds; a pixel is predicted positive when ``prob >= t``.

    Returns:
        (T, 3) int64 array of (TP, FP, FN).
    """
    if prob.shape != target.shape or prob.shape != valid.shape:
        raise ValueError(f'prob {tuple(prob.shape)}, target {tuple(target.shape)} and valid '
                         f'{tuple(valid.shape)} must have the same (H, W) shape')
    p = prob.reshape(-1)[valid.reshape(-1)].float()
    y = (target.reshape(-1)[valid.reshape(-1)] > 0.5)
    thr = torch.as_tensor(list(thresholds), dtype=p.dtype, device=p.device)
    pos = p[:, None] >= thr[None]
    yy = y[:, None]
    tp = (pos & yy).sum(0)
    fp = (pos & ~yy).sum(0)
    fn = (~pos & yy).sum(0)
    return torch.stack([tp, fp, fn], dim=1).cpu().numpy().astype(np.int64)


def _field(obj: Any, key: str, default=None):
    """``obj[key]`` for dicts (``to_dict()`` outputs), ``getattr`` for data elements."""
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


@METRICS.register_module()
class BEVIoUMetric(BaseMetric):
    """IoU per BEV class, accumulated over the split, at fixed and best thresholds.

    Reads from each data sample (the segmentor's ``predict`` output):

    * ``pred_bev``: ``seg`` (G', H, W) probabilities of the predicted groups named by
      ``pred_bev.groups``; ``map`` (L', H, W) of the layers ``pred_bev.map_layers``;
    * ``gt_bev``: ``seg``, ``visibility`` (G, H, W) and ``map`` (L, H, W), channels named by
      the sample's ``bev_target_groups`` / ``bev_map_layers``;
    * ``bev_range``, ``bev_resolution`` (only with ``distances``).

    Reported keys, for each class ``c`` (object groups and map layers):
    ``c/iou@0.40`` ... one per threshold, ``c/iou_max`` (official: best threshold),
    ``c/iou_max_thr`` (that threshold); with ``distances`` also ``c/iou@0.50_beyond20m`` and
    ``c/iou_max_beyond20m`` style keys; with several classes ``mean/iou@0.50`` and
    ``mean/iou_max``. An empty union gives IoU 0 (as the official code).

    Args:
        classes: class names to evaluate (groups and/or map layers); None = all predicted.
        thresholds: the thresholds of the max (official: 0.40, 0.45, 0.50).
        fixed_threshold: threshold reported on its own (added to ``thresholds`` if absent).
        min_visibility: 0 = no filtering; 2 = GaussianLSS "visibility filtering"; a dict
            ``{group: int}`` filters each object group by its own token (others: 0).
        distances: minimum distances from the ego in metres for the extra distance IoUs.
        collect_device: 'cpu' or 'gpu' for collecting results across ranks.
        prefix: prefix of the keys (None: the keys above as they are).
    """

    default_prefix = ''

    def __init__(self, classes: Sequence[str] | None = None,
                 thresholds: Sequence[float] = (0.40, 0.45, 0.50),
                 fixed_threshold: float = 0.5,
                 min_visibility: int | dict[str, int] = 0,
                 distances: Sequence[float] = (), collect_device: str = 'cpu',
                 prefix: str | None = None) -> None:
        super().__init__(collect_device=collect_device, prefix=prefix)
        thr = sorted({round(float(t), 6) for t in thresholds}
                     | {round(float(fixed_threshold), 6)})
        if not thr or thr[0] <= 0 or thr[-1] >= 1:
            raise ValueError(f'BEVIoUMetric: thresholds must lie in (0, 1), got {thr}')
        self.max_thresholds = tuple(sorted({round(float(t), 6) for t in thresholds}))
        if not self.max_thresholds:
            raise ValueError('BEVIoUMetric: thresholds must not be empty')
        self.thresholds = tuple(thr)
        self.fixed_threshold = round(float(fixed_threshold), 6)
        self.min_visibility = check_min_visibility(min_visibility, 'BEVIoUMetric', classes)
        self.distances = tuple(float(d) for d in distances)
        if any(d < 0 for d in self.distances):
            raise ValueError(f'BEVIoUMetric: distances must be >= 0 m, got {self.distances}')
        self.classes = None if classes is None else tuple(classes)

    # -- per sample -------------------------------------------------------------------------
    def _distance_masks(self, sample: Any, shape: tuple[int, int],
                        device: torch.device) -> list[torch.Tensor]:
        if not self.distances:
            return []
        bev_range = _field(sample, 'bev_range')
        res = _field(sample, 'bev_resolution')
        if bev_range is None or res is None:
            raise KeyError('BEVIoUMetric with distances needs bev_range and bev_resolution in '
                           'the data sample metainfo (GaussianLSSBEVTargets writes them)')
        xs, ys = bev_pixel_centers(bev_range, res, shape, device)
        dist = torch.sqrt(ys[:, None] ** 2 + xs[None, :] ** 2)
        return [dist >= d for d in self.distances]

    def process(self, data_batch: Any, data_samples: Sequence[Any]) -> None:
        """Add the TP/FP/FN of each sample's classes to ``self.results``."""
        for sample in data_samples:
            pred = _field(sample, 'pred_bev')
            gt = _field(sample, 'gt_bev')
            if pred is None or gt is None:
                raise KeyError('BEVIoUMetric needs pred_bev and gt_bev in every data sample '
                               '(the segmentor predict output with gt_bev from the pipeline)')
            counts: dict[str, np.ndarray] = {}
            gt_groups = list(_field(sample, 'bev_target_groups', None) or [])
            gt_layers = list(_field(sample, 'bev_map_layers', None) or [])
            pairs = []  # (name, prob, target, is_object, visibility or None)
            pred_seg = _field(pred, 'seg')
            pred_groups = (_field(pred, 'groups', None) or []) if pred_seg is not None else []
            for i, name in enumerate(pred_groups):
                if self.classes is not None and name not in self.classes:
                    continue
                if name not in gt_groups:
                    raise KeyError(f'BEVIoUMetric: predicted group {name!r} has no ground '
                                   f'truth; bev_target_groups = {gt_groups}')
                g = gt_groups.index(name)
                vis = _field(gt, 'visibility')
                pairs.append((name, pred_seg[i], _field(gt, 'seg')[g], True,
                              None if vis is None else vis[g]))
            pred_map = _field(pred, 'map')
            for i, name in enumerate(_field(pred, 'map_layers', None) or []):
                if self.classes is not None and name not in self.classes:
                    continue
                if name not in gt_layers:
                    raise KeyError(f'BEVIoUMetric: predicted map layer {name!r} has no ground '
                                   f'truth; bev_map_layers = {gt_layers}')
                pairs.append((name, pred_map[i], _field(gt, 'map')[gt_layers.index(name)],
                              False, None))
            for name, prob, target, is_object, vis in pairs:
                prob = torch.as_tensor(prob)
                target = torch.as_tensor(target).to(prob.device)
                valid = torch.ones_like(target, dtype=torch.bool)
                min_vis = min_visibility_for(self.min_visibility, name) if is_object else 0
                if min_vis > 1:
                    if vis is None:
                        raise KeyError('BEVIoUMetric: min_visibility > 1 needs '
                                       'gt_bev.visibility')
                    vis = torch.as_tensor(vis).to(prob.device)
                    valid = visibility_valid_mask(vis, min_vis)
                masks = [valid] + [valid & m for m in
                                   self._distance_masks(sample, tuple(prob.shape), prob.device)]
                counts[name] = np.stack([bev_confusion_counts(prob, target, m, self.thresholds)
                                         for m in masks])
            self.results.append(counts)

    # -- split ------------------------------------------------------------------------------
    def compute_metrics(self, results: list) -> dict[str, float]:
        """Sum the counts over the split and turn them into IoUs."""
        totals: dict[str, np.ndarray] = {}
        if not results and self.classes is not None:
            # no sample at all (empty split or indices): IoU 0 under the usual keys, so that
            # a run's checkpoint rule (save_best) and its log keep working, with a warning
            MMLogger.get_current_instance().warning(
                'BEVIoUMetric: no sample was evaluated (empty dataset or indices); reporting '
                f'IoU 0 for {list(self.classes)}')
            totals = {name: np.zeros((1 + len(self.distances), len(self.thresholds), 3),
                                     np.int64) for name in self.classes}
        for counts in results:
            for name, c in counts.items():
                totals[name] = totals[name] + c if name in totals else c.copy()
        if not totals:
            raise ValueError('BEVIoUMetric: no class was evaluated (empty split, or classes '
                             f'{self.classes} not predicted)')
        out: dict[str, float] = {}
        fixed_idx = self.thresholds.index(self.fixed_threshold)
        max_idx = [self.thresholds.index(t) for t in self.max_thresholds]
        suffixes = [''] + [f'_beyond{d:g}m' for d in self.distances]
        per_class_fixed, per_class_max = [], []
        for name, c in totals.items():
            tp, fp, fn = c[..., 0], c[..., 1], c[..., 2]
            union = tp + fp + fn
            iou = np.where(union > 0, tp / np.maximum(union, 1), 0.0)  # (1 + D, T)
            for k, suffix in enumerate(suffixes):
                if suffix:
                    out[f'{name}/iou@{self.fixed_threshold:.2f}{suffix}'] = float(
                        iou[k, fixed_idx])
                else:
                    for j, t in enumerate(self.thresholds):
                        out[f'{name}/iou@{t:.2f}'] = float(iou[k, j])
                best = max(max_idx, key=lambda j: iou[k, j])
                out[f'{name}/iou_max{suffix}'] = float(iou[k, best])
                if not suffix:
                    out[f'{name}/iou_max_thr'] = float(self.thresholds[best])
            per_class_fixed.append(float(iou[0, fixed_idx]))
            per_class_max.append(float(iou[0, max(max_idx, key=lambda j: iou[0, j])]))
        if len(totals) > 1:
            out[f'mean/iou@{self.fixed_threshold:.2f}'] = float(np.mean(per_class_fixed))
            out['mean/iou_max'] = float(np.mean(per_class_max))
        MMLogger.get_current_instance().info(
            'BEV IoU: ' + ', '.join(f'{k}={v:.4f}' for k, v in out.items()
                                    if k.endswith('iou_max') or '@0.50' in k))
        return out
