"""Create the info files of a dataset for GaussianLSS (mmdet3d v2 format + GaussianLSS keys).

Usage (mmdet3d's command line, nuScenes only)::

    python tools/dataset_converters/create_data.py nuscenes --root-path data/nuscenes \
        --version v1.0-trainval [--out-dir data/nuscenes] [--extra-tag nuscenes] \
        [--max-sweeps 10] [--no-map-check]

writes ``<out-dir>/<extra-tag>_infos_train.pkl`` and ``_val.pkl`` (v1.0-mini: the devkit's
mini_train/mini_val; v1.0-test: ``_infos_test.pkl``). The content is made by mmdet3d 1.4's own
converter, plus per-instance ``visibility``/``category_name`` and per-sample
``map_location``/``scene_token`` (see
``projects/GaussianLSS/gaussianlss/datasets/nuscenes_converter.py``). Unlike mmdet3d's script it
does not build the LiDAR ground-truth database (GaussianLSS is camera-only).
"""
from __future__ import annotations

import argparse
import sys


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('dataset', choices=['nuscenes'], help='dataset name')
    parser.add_argument('--root-path', default='./data/nuscenes',
                        help='dataset root (holding v1.0-*/, samples/, sweeps/, maps/)')
    parser.add_argument('--version', default='v1.0-trainval',
                        choices=['v1.0-trainval', 'v1.0-mini', 'v1.0-test'])
    parser.add_argument('--out-dir', default=None, help='output folder (default: root path)')
    parser.add_argument('--extra-tag', default='nuscenes', help='prefix of the info files')
    parser.add_argument('--max-sweeps', type=int, default=10,
                        help='previous LiDAR sweeps listed per sample')
    parser.add_argument('--no-map-check', action='store_true',
                        help='do not require maps/expansion/<location>.json')
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    from projects.GaussianLSS.gaussianlss.datasets.nuscenes_converter import (
        create_nuscenes_infos)

    return create_nuscenes_infos(
        root_path=args.root_path, version=args.version, out_dir=args.out_dir,
        info_prefix=args.extra_tag, max_sweeps=args.max_sweeps,
        check_maps=not args.no_map_check)


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, KeyError, ValueError) as err:
        print(f'create_data.py: error: {err}', file=sys.stderr)
        sys.exit(2)
