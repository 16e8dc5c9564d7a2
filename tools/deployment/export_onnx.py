"""Export a GaussianLSS segmentor or BEVDet-style detector to ONNX.

Usage::

    python tools/deployment/export_onnx.py CONFIG CHECKPOINT --out FILE.onnx
        [--splat custom|standard] [--batch-size B] [--static-batch] [--data-root DIR]
        [--no-verify] [--threads T] [--cfg-options key=value ...]

``CHECKPOINT`` may be ``none`` (the random initialisation). The example batch that is traced
is the first test batch of the config (``--data-root`` replaces the config's root). Inputs of
the file: ``imgs`` (B, N, 3, H, W, normalised as the config's data
preprocessor does), ``lidar2img``, ``img_aug_matrix`` (B, N, 4, 4) and ``lidar_aug_matrix``
(B, 4, 4), float64; outputs: the segmentation head's logits or the detector's raw CenterHead
maps (``task{t}.{key}``). ``--splat custom`` (default) exports the splat as one
``gaussian_lss::RasterizeBEVGaussians`` node (ONNX Runtime runs it through the custom-op
library); ``--splat standard`` as standard ONNX operators only (``blend='sum'`` models). The
file passes ``onnx.checker``; unless ``--no-verify`` it is run in ONNX Runtime on the example
batch and the max abs difference to PyTorch eager is printed per output. docs/deployment.md.
"""
from __future__ import annotations

import argparse
import sys

from projects.GaussianLSS.gaussianlss_tools import tool_utils


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='Export a GaussianLSS model to ONNX')
    p.add_argument('config', help='config file')
    p.add_argument('checkpoint', help="checkpoint file, or 'none' for the random init")
    p.add_argument('--out', required=True, help='the .onnx file to write')
    p.add_argument('--splat', choices=['custom', 'standard'], default='custom',
                   help="'custom': one gaussian_lss node (default); 'standard': standard ONNX "
                        "operators only (blend='sum' models)")
    p.add_argument('--batch-size', type=int, default=1, help='batch of the traced example')
    p.add_argument('--static-batch', action='store_true',
                   help='fix the batch axis at --batch-size (default: dynamic)')
    p.add_argument('--float32', action='store_true',
                   help='no float64 in the graph: float32 camera matrices and geometry (for '
                        'TensorRT, which has no float64 tensors)')
    p.add_argument('--data-root', default=None, help="replace the datasets' data_root")
    p.add_argument('--no-verify', action='store_true',
                   help='skip the ONNX Runtime vs PyTorch comparison on the example')
    p.add_argument('--threads', type=int, default=None, help='torch / ONNX Runtime threads')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    args = p.parse_args(argv)
    if args.batch_size < 1:
        p.error('--batch-size must be >= 1')
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    import torch

    from projects.GaussianLSS.gaussianlss_tools.deployment import (check_splat_mode, export_onnx,
                                                             inputs_from_batch)

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    cfg = tool_utils.load_config(args.config, args.cfg_options, args.data_root)
    model = tool_utils.build_model(cfg, args.checkpoint)
    check_splat_mode(model, args.splat)  # before reading any data
    batch = next(iter(tool_utils.build_loader(cfg, 'test', batch_size=args.batch_size)))
    with torch.no_grad():
        inputs, _ = inputs_from_batch(model, batch)
    path = export_onnx(model, inputs, args.out, splat=args.splat,
                       dynamic_batch=not args.static_batch, float32=args.float32,
                       metadata=dict(config=str(args.config), checkpoint=str(args.checkpoint)))
    batch = f'fixed at {args.batch_size}' if args.static_batch else 'dynamic'
    print(f'export_onnx: wrote {path} ({path.stat().st_size / 2**20:.1f} MiB, splat '
          f'{args.splat}, batch {batch}), onnx.checker: ok')
    result = dict(path=str(path), splat=args.splat)
    if not args.no_verify:
        from projects.GaussianLSS.gaussianlss_tools.deployment.runtime import compare_with_eager
        diffs = compare_with_eager(model, path, inputs, args.threads)
        worst = max(diffs.values()) if diffs else 0.0
        print(f'export_onnx: ONNX Runtime vs PyTorch eager on the example batch: max abs '
              f'difference {worst:.3g} over {len(diffs)} outputs')
        result['max_abs_diff'] = diffs
    return result


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError, RuntimeError) as err:
        print(f'export_onnx.py: error: {err}', file=sys.stderr)
        sys.exit(2)
