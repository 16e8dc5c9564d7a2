"""Evaluate an exported ONNX model in ONNX Runtime (CPU) with the metric of tools/test.py.

Usage::

    python tools/deployment/test_onnx.py CONFIG FILE.onnx [--data-root DIR] [--work-dir DIR]
        [--out-json FILE] [--threads T] [--cfg-options key=value ...]

The config's test dataloader feeds the file (through the config's data preprocessor); the
network runs in ONNX Runtime (the ``gaussian_lss`` node through the splatting op's custom-op
library when the file has one); the model's own heads decode the outputs in Python (the
segmentation head's sigmoids, CenterHead's box decoding and NMS) and the config's
``test_evaluator`` scores them: the BEV IoUs (``vehicle/iou@0.50``, ...) or the devkit's
NDS/mAP, under the names ``tools/test.py`` prints. The model is built from the config only
for its data preprocessor and decoding, which have no weights: no checkpoint is needed.
``--out-json`` writes the metrics as tools/test.py does. docs/deployment.md.
"""
from __future__ import annotations

import argparse
import json
import os.path as osp
import sys
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='Evaluate an exported ONNX model in ONNX Runtime')
    p.add_argument('config', help='the config the model was exported from')
    p.add_argument('onnx', help='the .onnx file (tools/deployment/export_onnx.py)')
    p.add_argument('--data-root', default=None, help="replace the datasets' data_root")
    p.add_argument('--work-dir', default=None,
                   help='where a detection submission goes (default: work_dirs/<onnx name>)')
    p.add_argument('--out-json', help='write the metrics to this JSON file')
    p.add_argument('--threads', type=int, default=None, help='ONNX Runtime / torch threads')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    import torch

    from projects.GaussianLSS.gaussianlss_tools.deployment.runtime import evaluate

    if not osp.isfile(args.onnx):
        raise FileNotFoundError(f'ONNX file not found: {args.onnx}')
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    cfg = tool_utils.load_config(args.config, args.cfg_options, args.data_root)
    model = tool_utils.build_model(cfg)  # data preprocessor and decoding only
    loader = tool_utils.build_loader(cfg, 'test')
    work_dir = args.work_dir or osp.join('work_dirs', Path(args.onnx).stem)
    metrics = evaluate(model, loader, cfg.test_evaluator, args.onnx, args.threads,
                       results_dir=osp.join(work_dir, 'results'))
    for name, value in metrics.items():
        print(f'{name}: {value:.4f}')
    if args.out_json:
        Path(args.out_json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out_json).write_text(json.dumps(metrics, indent=2))
    return metrics


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError, RuntimeError) as err:
        print(f'test_onnx.py: error: {err}', file=sys.stderr)
        sys.exit(2)
