"""Generate a synthetic nuScenes v1.0-mini dataset (the default data of the quickstart and tests).

Usage::

    python tools/dataset_converters/create_synthetic_nuscenes.py \\
        --out-dir data/nuscenes_synthetic --preset default
    python tools/dataset_converters/create_synthetic_nuscenes.py --out-dir /tmp/nus_tiny \\
        --preset tiny --seed 1 --num-scenes 3 --samples-per-scene 5 --image-size 800 450

The output loads with ``nuscenes.NuScenes(version='v1.0-mini', dataroot=OUT_DIR)``; run
``tools/dataset_converters/create_data.py`` on it next to make the info files.

The generator is the package ``projects.GaussianLSS.nuscenes_synthetic``, which needs only
numpy, opencv, shapely and pyquaternion (not torch or mmdet3d).
"""
from __future__ import annotations

import argparse
import sys
import time

from projects.GaussianLSS.nuscenes_synthetic import generate_synthetic_nuscenes


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out-dir', required=True, help='dataset root to create')
    parser.add_argument('--preset', default='default', choices=['tiny', 'default'],
                        help='tiny: tests (2 scenes x 3 keyframes, 400x225); default: '
                             'quickstart (10 scenes x 20 keyframes, 1600x900)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (>= 0)')
    parser.add_argument('--num-scenes', type=int, default=None,
                        help='2..10 v1.0-mini scenes (keeps one mini_train and one mini_val)')
    parser.add_argument('--scenes', nargs='+', default=None, metavar='NAME',
                        help='explicit v1.0-mini scene names instead of --num-scenes')
    parser.add_argument('--samples-per-scene', type=int, default=None,
                        help='keyframes per scene (2 Hz)')
    parser.add_argument('--image-size', type=int, nargs=2, default=None,
                        metavar=('WIDTH', 'HEIGHT'), help='camera image size in pixels')
    parser.add_argument('--density', type=float, default=None,
                        help='scale of the number of objects (1.0: nuScenes-like)')
    parser.add_argument('--workers', type=int, default=None,
                        help='rendering processes (default: one per CPU core)')
    parser.add_argument('--write-debug', action='store_true',
                        help='also write per-pixel object ids and depths under OUT_DIR/debug/')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace a dataset already in --out-dir')
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    overrides = dict(num_scenes=args.num_scenes, scene_names=args.scenes,
                     samples_per_scene=args.samples_per_scene, image_size=args.image_size,
                     density=args.density, workers=args.workers, overwrite=args.overwrite,
                     write_debug=args.write_debug)
    overrides = {k: v for k, v in overrides.items() if v is not None and v is not False}
    start = time.perf_counter()
    try:
        out = generate_synthetic_nuscenes(args.out_dir, preset=args.preset, seed=args.seed,
                                          progress=lambda m: print(m, flush=True),
                                          **overrides)
    except (ValueError, FileExistsError) as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    print(f'done in {time.perf_counter() - start:.1f} s: {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
