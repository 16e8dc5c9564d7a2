"""Browse a dataset before training: BEV targets and projected 3D boxes of data samples.

Usage::

    python tools/misc/browse_dataset.py CONFIG [--split train|val|test] [--num-samples N |
        --indices I ...] [--out-dir DIR] [--data-root DIR] [--cfg-options ...]

Runs the split's pipeline (with its augmentation: the train split shows augmented samples)
up to, not including, ``PackGaussianLSSInputs`` and writes ``<out-dir>/<index>_<token>.png``:
the six augmented camera images with every ground-truth box projected as a wireframe (colour
= class, legend below) and, per BEV target group and map layer, its target in the augmented
LiDAR frame (forward up) with the box footprints drawn over it. Boxes that fall off their
targets, or wireframes off their objects, point at a calibration, augmentation or frame bug.
"""
from __future__ import annotations

import argparse
import copy
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils

PACKERS = ('PackGaussianLSSInputs', 'Pack3DDetInputs')


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='draw BEV targets and projected boxes of samples')
    p.add_argument('config')
    p.add_argument('--split', default='train', choices=['train', 'val', 'test'])
    p.add_argument('--num-samples', type=int, default=4)
    p.add_argument('--indices', type=int, nargs='+')
    p.add_argument('--out-dir', default='work_dirs/browse_dataset')
    p.add_argument('--data-root', default=None)
    p.add_argument('--cfg-options', nargs='+', action=DictAction)
    args = p.parse_args(argv)
    if args.num_samples < 1:
        p.error('--num-samples must be >= 1')
    return args


def unpacked_sample(dataset, index: int) -> dict:
    """The pipeline's output for ``index`` before the packing transform."""
    transforms = list(dataset.pipeline.transforms)
    if transforms and type(transforms[-1]).__name__ in PACKERS:
        transforms = transforms[:-1]
    results = copy.deepcopy(dataset.get_data_info(index))
    # what Det3DDataset.prepare_data adds before the pipeline
    results['box_type_3d'] = dataset.box_type_3d
    results['box_mode_3d'] = dataset.box_mode_3d
    for t in transforms:
        results = t(results)
        if results is None:
            raise RuntimeError(f'{type(t).__name__} dropped sample {index}')
    return results


def main(argv: list[str] | None = None) -> list[Path]:
    import cv2
    from mmdet3d.registry import DATASETS

    from projects.GaussianLSS.gaussianlss_tools.figures import data_sample_figure

    args = parse_args(argv)
    cfg = tool_utils.load_config(args.config, args.cfg_options, args.data_root)
    key = f'{args.split}_dataloader'
    if key not in cfg:
        raise KeyError(f'{args.config} has no {key}')
    dataset = DATASETS.build(cfg[key].dataset)
    indices = args.indices or list(range(min(args.num_samples, len(dataset))))
    for i in indices:
        if not 0 <= i < len(dataset):
            raise IndexError(f'--indices: {i} is outside the {args.split} split of '
                             f'{len(dataset)} samples')
    names = list(dataset.metainfo.get('classes', []))
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i in indices:
        results = unpacked_sample(dataset, i)
        pic = data_sample_figure(results, class_names=names)
        path = out_dir / f"{i:05d}_{str(results.get('token', 'sample'))[:12]}.png"
        cv2.imwrite(str(path), pic)
        written.append(path)
        n = 0 if results.get('gt_bboxes_3d') is None else len(results['gt_bboxes_3d'])
        print(f'wrote {path} ({pic.shape[1]}x{pic.shape[0]}, {n} boxes)', flush=True)
    return written


if __name__ == '__main__':
    main()
