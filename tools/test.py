"""Evaluate a GaussianLSS checkpoint with mmengine's Runner (mmdet3d 1.4's command line).

Usage::

    python tools/test.py CONFIG CHECKPOINT [--work-dir DIR] [--out-json FILE]
        [--data-root DIR] [--show-dir DIR [--score-thr T]]
        [--cfg-options key=value ...] [--launcher pytorch]

Prints the metrics of the config's ``test_evaluator`` (the BEV IoUs, e.g.
``vehicle/iou@0.50``, or the devkit's NDS/mAP, whose ``results_nusc.json`` lands under
``<work dir>/results``) and, with ``--out-json``, writes them to FILE. ``--show-dir`` draws
every test sample, prediction against ground truth, as ``DIR/<sample_idx>_<token>.png``
(``GaussianLSSShowResultsHook``: boxes in BEV and on the cameras for detection, with
``--score-thr`` the lowest score drawn; the BEV maps for segmentation). A checkpoint that
does not fit the config's model (keys missing or extra, shapes that differ) stops the run
with those keys (``GaussianLSSCheckpointMatchHook``). It runs from any working directory (see
tools/__init__.py).
"""
from __future__ import annotations

import argparse
import json
import os
import os.path as osp
import sys
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils  # the code train.py and test.py share


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    parser = argparse.ArgumentParser(description='Test (evaluate) a GaussianLSS BEV model')
    parser.add_argument('config', help='test config file path')
    parser.add_argument('checkpoint', help='checkpoint file')
    parser.add_argument('--work-dir', help='folder for the evaluation logs')
    parser.add_argument('--out-json', help='write the metrics to this JSON file')
    parser.add_argument('--data-root', help='dataset root replacing the config\'s (datasets, '
                        'and the evaluators\' files inside it)')
    parser.add_argument('--show-dir', help='draw every test sample (prediction vs ground '
                        'truth) as a PNG in this folder')
    parser.add_argument('--score-thr', type=float, default=None,
                        help='with --show-dir: boxes scoring below it are not drawn (0.1)')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='override config keys, e.g. test_evaluator.min_visibility=2')
    parser.add_argument('--launcher', choices=['none', 'pytorch', 'slurm', 'mpi'],
                        default='none', help='job launcher')
    parser.add_argument('--local_rank', '--local-rank', type=int, default=0)
    args = parser.parse_args(argv)
    if args.score_thr is not None:
        if args.show_dir is None:
            parser.error('--score-thr only applies to the pictures of --show-dir')
        if not 0.0 <= args.score_thr <= 1.0:
            parser.error(f'--score-thr must be in [0, 1], got {args.score_thr}')
    if 'LOCAL_RANK' not in os.environ:
        os.environ['LOCAL_RANK'] = str(args.local_rank)
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    from mmengine.registry import RUNNERS
    from mmengine.runner import Runner

    if not osp.isfile(args.checkpoint):
        raise FileNotFoundError(f'checkpoint file not found: {args.checkpoint}')
    cfg = tool_utils.runner_config(args.config, args.launcher, args.cfg_options, args.work_dir,
                                   args.data_root)
    cfg.load_from = args.checkpoint
    # mmengine loads load_from non-strictly; an evaluation must get every weight it needs
    cfg.custom_hooks = list(cfg.get('custom_hooks') or []) + [
        dict(type='GaussianLSSCheckpointMatchHook')]
    if args.show_dir is not None:
        # in place of mmdet3d's Det3DVisualizationHook (its 3D views need open3d)
        cfg.default_hooks.visualization = dict(
            type='GaussianLSSShowResultsHook', out_dir=args.show_dir,
            score_thr=0.1 if args.score_thr is None else args.score_thr)
    # --launcher pytorch without CUDA: gloo process group and CPU DDP
    tool_utils.setup_cpu_distributed(cfg)
    runner = Runner.from_cfg(cfg) if 'runner_type' not in cfg else RUNNERS.build(cfg)
    metrics = runner.test()
    metrics = {k: float(v) for k, v in metrics.items()}
    if args.out_json:
        Path(args.out_json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out_json).write_text(json.dumps(metrics, indent=2))
    return metrics


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError) as err:
        print(f'test.py: error: {err}', file=sys.stderr)
        sys.exit(2)
