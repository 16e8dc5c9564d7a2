"""mmdet3d's ``NuScenesMetric`` that survives an evaluation without a single predicted box.

A model early in training (or broken) can predict no box in any sample, or only boxes beyond
the devkit's class ranges, which mmdet3d drops while formatting. The submission then has no
box, and the nuScenes devkit stops with ``Exception: Error: Invalid box type: None``
(``filter_eval_boxes`` takes the box type from the first box); with no sample at all
mmdet3d's ``format_results`` stops with an ``IndexError``. Either ends a training run at its
first validation. What the devkit would score for such a submission is known: no true
positive, so every AP is 0, every TP error is 1 (``calc_tp``'s value without a match; NaN
where the devkit leaves the error out: traffic_cone attr/vel/orient, barrier attr/vel) and
NDS 0. :class:`GaussianLSSNuScenesMetric` reports exactly these, under mmdet3d's metric
names, with a warning, and otherwise is ``NuScenesMetric`` unchanged (the submission is still
written to ``jsonfile_prefix``).
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional

import mmengine
from mmdet3d.evaluation.metrics import NuScenesMetric
from mmdet3d.registry import METRICS
from mmengine.logging import MMLogger

__all__ = ['GaussianLSSNuScenesMetric', 'empty_submission_metrics']

# TP errors the devkit does not compute for a class (evaluate.py, DetectionEval.evaluate)
_NOT_EVALUATED = {'traffic_cone': ('attr_err', 'vel_err', 'orient_err'),
                  'barrier': ('attr_err', 'vel_err')}


def empty_submission_metrics(classes: List[str], eval_config, error_names: Dict[str, str],
                             prefix: str) -> Dict[str, float]:
    """The metrics of ``NuScenesMetric._evaluate_single`` for a submission without boxes."""
    from nuscenes.eval.detection.constants import TP_METRICS

    out: Dict[str, float] = {}
    for name in classes:
        for d in eval_config.dist_ths:
            out[f'{prefix}/{name}_AP_dist_{float(d)}'] = 0.0
        for err in TP_METRICS:
            out[f'{prefix}/{name}_{err}'] = (math.nan if err in _NOT_EVALUATED.get(name, ())
                                             else 1.0)
    for err in TP_METRICS:
        out[f'{prefix}/{error_names[err]}'] = 1.0
    out[f'{prefix}/NDS'] = 0.0
    out[f'{prefix}/mAP'] = 0.0
    return out


@METRICS.register_module()
class GaussianLSSNuScenesMetric(NuScenesMetric):
    """``NuScenesMetric`` with NDS 0 / mAP 0 and a warning for a submission without boxes."""

    def compute_metrics(self, results: List[dict]) -> Dict[str, float]:
        if not results:
            # mmengine has already warned that process() added nothing
            MMLogger.get_current_instance().warning(
                'GaussianLSSNuScenesMetric: no sample was evaluated (empty dataset or '
                'indices); reporting NDS 0 and mAP 0')
            return {} if self.format_only else empty_submission_metrics(
                list(self.dataset_meta['classes']), self.eval_detection_configs,
                self.ErrNameMapping, 'pred_instances_3d_NuScenes')
        return super().compute_metrics(results)

    def _evaluate_single(self, result_path: str, classes: Optional[List[str]] = None,
                         result_name: str = 'pred_instances_3d') -> Dict[str, float]:
        submission = mmengine.load(result_path)
        num_boxes = sum(len(boxes) for boxes in submission['results'].values())
        if num_boxes == 0:
            MMLogger.get_current_instance().warning(
                f'GaussianLSSNuScenesMetric: the submission {result_path} has no box in any of '
                f'its {len(submission["results"])} samples (the model predicted none, or only '
                'boxes beyond the class ranges of the nuScenes evaluation); the devkit cannot '
                'evaluate it: reporting NDS 0 and mAP 0 (every AP 0, every TP error 1)')
            return empty_submission_metrics(list(classes), self.eval_detection_configs,
                                            self.ErrNameMapping, f'{result_name}_NuScenes')
        return super()._evaluate_single(result_path, classes=classes, result_name=result_name)
