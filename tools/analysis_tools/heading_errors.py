"""Signed heading errors of a detector's matched boxes: is the axis wrong, or front and back?

Usage::

    python tools/analysis_tools/heading_errors.py RESULTS_NUSC.json --data-root ROOT
        [--version v1.0-mini] [--classes car truck ...] [--dist 2.0] [--min-score 0.2]
        [--bins 8] [--out FILE.json]

RESULTS_NUSC.json is a nuScenes detection submission (``results_nusc.json``, which the
configs' metric writes under ``<work_dir>/results/pred_instances_3d/``). The ground truth and
both box sets go through the devkit's own loaders and filters (``load_gt``, class ranges,
boxes without LiDAR or radar points dropped: what ``NuScenesMetric`` evaluates). Predictions
of a class, best score first, take the nearest unmatched ground-truth box of the same sample
within ``--dist`` metres of its centre (the devkit's matching at one threshold).

For every matched pair the signed difference ``predicted yaw - true yaw`` wrapped to
``[-pi, pi)`` goes into a histogram. NDS's orientation error (AOE) is the mean of its absolute
value, which cannot tell two failures apart:

* the heading's **axis** is wrong (a yaw convention error, a box turned by pi/2): the
  histogram's mass moves away from 0 as a whole;
* **front and back** are guessed (a detector that reads the footprint's elongation and not
  the vehicle's front): two modes, at 0 and at +-pi.

``aligned`` is the fraction of matches within 0.3 rad of the true heading, ``reversed`` within
0.3 rad of the opposite one.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

TOLERANCE = 0.3  # rad: "within 0.3 rad" of the learning criterion


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('results', help='results_nusc.json (a nuScenes detection submission)')
    p.add_argument('--data-root', required=True, help='the nuScenes root the results are of')
    p.add_argument('--version', default='v1.0-mini', help='devkit version (v1.0-mini or '
                                                          'v1.0-trainval)')
    p.add_argument('--eval-set', default=None, help="the split (default: 'mini_val' for "
                                                    "v1.0-mini, 'val' otherwise)")
    p.add_argument('--classes', nargs='+', default=['car', 'truck', 'bus', 'pedestrian'],
                   help='detection classes to report')
    p.add_argument('--dist', type=float, default=2.0, help='matching distance, metres')
    p.add_argument('--min-score', type=float, default=0.0,
                   help='leave out predictions scoring below this (default 0: all, as the '
                        'devkit)')
    p.add_argument('--bins', type=int, default=8, help='histogram bins over [-pi, pi)')
    p.add_argument('--out', default=None, help='write the numbers to this JSON file')
    args = p.parse_args(argv)
    if args.dist <= 0 or args.bins < 2:
        p.error(f'--dist must be > 0 and --bins >= 2, got {args.dist} and {args.bins}')
    return args


def wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def match_headings(pred_boxes, gt_boxes, name: str, dist: float, min_score: float
                   ) -> np.ndarray:
    """Signed heading errors (rad) of the class ``name``'s matched pairs.

    Args:
        pred_boxes, gt_boxes: devkit ``EvalBoxes`` of ``DetectionBox``.
        name: detection class.
        dist: centre distance of a match, metres.
        min_score: predictions below it are left out.
    """
    from nuscenes.eval.common.utils import quaternion_yaw
    from pyquaternion import Quaternion

    preds = [b for b in pred_boxes.all if b.detection_name == name
             and b.detection_score >= min_score]
    preds.sort(key=lambda b: -b.detection_score)
    gts = {tok: [b for b in gt_boxes[tok] if b.detection_name == name]
           for tok in gt_boxes.sample_tokens}
    taken = {tok: np.zeros(len(boxes), bool) for tok, boxes in gts.items()}
    errors = []
    for p in preds:
        boxes = gts.get(p.sample_token, [])
        if not boxes:
            continue
        d = np.array([math.dist(p.translation[:2], g.translation[:2]) for g in boxes])
        d[taken[p.sample_token]] = np.inf
        i = int(np.argmin(d))
        if d[i] >= dist:
            continue
        taken[p.sample_token][i] = True
        errors.append(quaternion_yaw(Quaternion(p.rotation))
                      - quaternion_yaw(Quaternion(boxes[i].rotation)))
    return wrap(np.array(errors, np.float64))


def summarise(errors: np.ndarray, bins: int) -> dict:
    """Counts, median |error|, aligned / reversed fractions and the histogram."""
    counts, edges = np.histogram(errors, bins=bins, range=(-math.pi, math.pi))
    n = len(errors)
    reversed_ = np.abs(wrap(errors + math.pi)) < TOLERANCE
    return dict(matched=n,
                median_abs=float(np.median(np.abs(errors))) if n else float('nan'),
                aligned=float(np.mean(np.abs(errors) < TOLERANCE)) if n else float('nan'),
                reversed=float(np.mean(reversed_)) if n else float('nan'),
                histogram=counts.tolist(), edges=edges.tolist())


def load_boxes(results: Path, data_root: str, version: str, eval_set: str):
    """The devkit's predictions and ground truth of ``eval_set``, filtered as it evaluates."""
    from nuscenes import NuScenes
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.loaders import (add_center_dist, filter_eval_boxes, load_gt,
                                              load_prediction)
    from nuscenes.eval.detection.data_classes import DetectionBox

    cfg = config_factory('detection_cvpr_2019')
    nusc = NuScenes(version=version, dataroot=data_root, verbose=False)
    pred, _ = load_prediction(str(results), cfg.max_boxes_per_sample, DetectionBox)
    gt = load_gt(nusc, eval_set, DetectionBox)
    missing = set(gt.sample_tokens) - set(pred.sample_tokens)
    if missing:
        raise ValueError(f'{results}: no predictions for {len(missing)} of the '
                         f'{len(gt.sample_tokens)} {eval_set} samples of {data_root} (e.g. '
                         f'{sorted(missing)[0]}): results of another split or dataset?')
    pred = filter_eval_boxes(nusc, add_center_dist(nusc, pred), cfg.class_range)
    gt = filter_eval_boxes(nusc, add_center_dist(nusc, gt), cfg.class_range)
    return pred, gt


def table(report: dict) -> str:
    edges = next(iter(report.values()))['edges']
    heads = [f'{a:+.1f}..{b:+.1f}' for a, b in zip(edges[:-1], edges[1:])]
    rows = ['| class | matched | median abs (rad) | aligned | reversed | ' + ' | '.join(heads)
            + ' |', '|---|---:|---:|---:|---:|' + '---:|' * len(heads)]
    for name, r in report.items():
        rows.append(f'| {name} | {r["matched"]} | {r["median_abs"]:.2f} | {r["aligned"]:.2f} | '
                    f'{r["reversed"]:.2f} | ' + ' | '.join(str(c) for c in r['histogram'])
                    + ' |')
    return '\n'.join(rows)


def main(argv=None) -> dict:
    args = parse_args(argv)
    results = Path(args.results)
    if not results.is_file():
        raise FileNotFoundError(f'{results}: no such results file')
    eval_set = args.eval_set or ('mini_val' if args.version == 'v1.0-mini' else 'val')
    pred, gt = load_boxes(results, args.data_root, args.version, eval_set)
    report = {name: summarise(match_headings(pred, gt, name, args.dist, args.min_score),
                              args.bins) for name in args.classes}
    print(table(report), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(dict(results=str(results), dist=args.dist,
                                                  min_score=args.min_score,
                                                  classes=report), indent=2))
    return report


if __name__ == '__main__':
    main()
