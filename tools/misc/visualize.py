"""Draw a model's predictions: one PNG per sample (the paper's qualitative figure).

Usage::

    python tools/misc/visualize.py CONFIG CHECKPOINT [--out-dir DIR] [--split test|val|train]
        [--num-samples N | --indices I ...] [--batch-size B] [--ellipses] [--max-ellipses K]
        [--tint-threshold T] [--data-root DIR] [--device cpu|cuda] [--cfg-options ...]

Each ``<out-dir>/<index>_<token>.png`` holds: the six camera images with the image regions
whose Gaussians the opacity threshold drops tinted magenta (GaussianLSS; ``--tint-threshold``
tints below another opacity), the predicted BEV of every head group with the ground-truth
outline in red and the ground truth itself, the depth uncertainty (the standard deviation
``sigma_d`` of each feature pixel's depth distribution, metres) and, with ``--ellipses``, the
``K`` most opaque splatted Gaussians as 1-sigma ellipses over the prediction. CHECKPOINT
``none`` draws the random initialisation (to check the tool, not the model).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='draw GaussianLSS predictions, one PNG per sample')
    p.add_argument('config')
    p.add_argument('checkpoint', help="checkpoint file ('none': random initialisation)")
    p.add_argument('--out-dir', default='work_dirs/visualize')
    p.add_argument('--split', default='test', choices=['train', 'val', 'test'])
    p.add_argument('--num-samples', type=int, default=4)
    p.add_argument('--indices', type=int, nargs='+', help='dataset indices (overrides '
                   '--num-samples)')
    p.add_argument('--batch-size', type=int, default=1)
    p.add_argument('--ellipses', action='store_true', help='draw the splatted Gaussians')
    p.add_argument('--max-ellipses', type=int, default=400)
    p.add_argument('--tint-threshold', type=float, default=None,
                   help="tint below this opacity (default: the model's opacity_threshold)")
    p.add_argument('--data-root', default=None)
    p.add_argument('--device', default='cpu')
    p.add_argument('--cfg-options', nargs='+', action=DictAction)
    args = p.parse_args(argv)
    if args.num_samples < 1 or args.batch_size < 1:
        p.error('--num-samples and --batch-size must be >= 1')
    return args


def main(argv: list[str] | None = None) -> list[Path]:
    import cv2

    from projects.GaussianLSS.gaussianlss_tools.figures import (predict_for_visualization,
                                                                prediction_figure)

    args = parse_args(argv)
    cfg = tool_utils.load_config(args.config, args.cfg_options, args.data_root)
    model = tool_utils.build_model(cfg, args.checkpoint, args.device)
    indices = args.indices if args.indices else None
    loader = tool_utils.build_loader(cfg, args.split, args.batch_size,
                                     indices=indices if indices else args.num_samples)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for data in loader:
        for vis in predict_for_visualization(model, data, with_gaussians=args.ellipses):
            pic = prediction_figure(vis, draw_ellipses=args.ellipses,
                                    max_ellipses=args.max_ellipses,
                                    tint_threshold=args.tint_threshold)
            meta = vis['metainfo']
            name = f"{int(meta.get('sample_idx', len(written))):05d}_" \
                   f"{str(meta.get('token', 'sample'))[:12]}.png"
            path = out_dir / name
            cv2.imwrite(str(path), pic)
            written.append(path)
            print(f'wrote {path} ({pic.shape[1]}x{pic.shape[0]})', flush=True)
    return written


if __name__ == '__main__':
    main()
