"""IoU against the minimum distance from the ego (the paper's distance figure).

Usage::

    python tools/analysis_tools/iou_vs_distance.py CONFIG CHECKPOINT [--compare CONFIG2 CHECKPOINT2]
        [--distances 0 10 20 30 40] [--out-dir DIR] [--data-root DIR] [--cfg-options ...]
    python tools/analysis_tools/iou_vs_distance.py --from-json A.json [B.json ...] --out-dir DIR

Each checkpoint is evaluated with ``tools/test.py`` and ``test_evaluator.distances`` set, so
:class:`BEVIoUMetric` also reports ``<class>/iou_max_beyond<d>m``: the IoU over the BEV pixels
whose centre is at least ``d`` metres from the ego (the LiDAR origin), summed over the split.
``--from-json`` reads metrics files written before (``tools/test.py --out-json`` with
distances, or this tool's ``<label>_metrics.json``). Writes ``iou_vs_distance.json``,
``iou_vs_distance.md`` and ``iou_vs_distance.png`` into ``--out-dir`` and prints the table.
"""
from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils

REPO_ROOT = Path(__file__).resolve().parents[2]
KEY = re.compile(r'^(?P<cls>[^/]+)/(?P<metric>iou_max|iou@[0-9.]+)_beyond(?P<d>[0-9.eE+-]+)m$')


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='IoU against the minimum distance from the ego')
    p.add_argument('config', nargs='?', help='config file')
    p.add_argument('checkpoint', nargs='?', help='checkpoint file')
    p.add_argument('--compare', nargs=2, metavar=('CONFIG2', 'CHECKPOINT2'),
                   help='a second model on the same plot')
    p.add_argument('--labels', nargs='+', help='curve names (default: the config names)')
    p.add_argument('--from-json', nargs='+', help='metrics JSON files instead of evaluating')
    p.add_argument('--distances', type=float, nargs='+', default=[0, 10, 20, 30, 40],
                   help='minimum distances in metres (default 0 10 20 30 40)')
    p.add_argument('--metric', default='iou_max', help="'iou_max' (default) or 'iou@0.50'")
    p.add_argument('--out-dir', required=True)
    p.add_argument('--data-root', default=None, help="replace the datasets' data_root")
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    args = p.parse_args(argv)
    if args.from_json is None and not (args.config and args.checkpoint):
        p.error('give CONFIG CHECKPOINT, or --from-json')
    if any(d < 0 for d in args.distances):
        p.error('--distances must be >= 0')
    return args


def distance_curves(metrics: dict, metric: str = 'iou_max') -> dict[str, tuple[list, list]]:
    """class -> (distances, IoUs) from ``<class>/<metric>_beyond<d>m`` keys, sorted by d."""
    curves: dict[str, list] = {}
    for key, v in metrics.items():
        m = KEY.match(key)
        if m and m['metric'] == metric:
            curves.setdefault(m['cls'], []).append((float(m['d']), float(v)))
    if not curves:
        raise KeyError(f'no <class>/{metric}_beyond<d>m keys in the metrics (was the metric '
                       'run with distances?)')
    return {c: ([d for d, _ in sorted(p)], [v for _, v in sorted(p)]) for c, p in curves.items()}


def evaluate(config: str, checkpoint: str, distances: list[float], out_json: Path,
             data_root: str | None, options: dict) -> dict:
    """``tools/test.py`` with the distances set; returns its metrics."""
    test = tool_utils.load_tool(REPO_ROOT / 'tools' / 'test.py')
    opts = dict(options)
    opts['test_evaluator.distances'] = list(distances)
    # one mmengine Visualizer per name and process: a fresh name keeps this run's logs here
    opts.setdefault('visualizer.name', f'iou_vs_distance_{out_json.stem}_{time.time_ns()}')
    if data_root is not None:
        root = data_root.rstrip('/') + '/'
        for split in ('train', 'val', 'test'):
            opts[f'{split}_dataloader.dataset.data_root'] = root

    return test.main([config, checkpoint, '--work-dir', str(out_json.parent / 'test_logs'),
                      '--out-json', str(out_json), '--cfg-options',
                      *tool_utils.cfg_option_strings(opts)])


def main(argv: list[str] | None = None) -> dict:
    from projects.GaussianLSS.gaussianlss_tools.plots import line_plot

    args = parse_args(argv)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs: list[tuple[str, dict]] = []
    if args.from_json:
        labels = args.labels or [Path(p).stem for p in args.from_json]
        for label, path in zip(labels, args.from_json):
            runs.append((label, json.loads(Path(path).read_text())))
    else:
        pairs = [(args.config, args.checkpoint)] + ([tuple(args.compare)] if args.compare
                                                    else [])
        labels = args.labels or [Path(c).stem for c, _ in pairs]
        if len(labels) != len(pairs):
            raise ValueError(f'--labels needs {len(pairs)} names, got {labels}')
        for label, (config, ckpt) in zip(labels, pairs):
            metrics = evaluate(config, ckpt, args.distances, out_dir / f'{label}_metrics.json',
                               args.data_root, dict(args.cfg_options or {}))
            runs.append((label, metrics))
    series, summary = {}, {}
    for label, metrics in runs:
        curves = distance_curves(metrics, args.metric)
        summary[label] = {c: dict(distances_m=d, iou=v) for c, (d, v) in curves.items()}
        for cls, xy in curves.items():
            series[f'{label} {cls}' if len(runs) > 1 else cls] = xy
    dists = sorted({d for xs, _ in series.values() for d in xs})
    names = list(series)
    rows = []
    for d in dists:
        row = [f'{d:g}']
        for n in names:
            xs, ys = series[n]
            row.append(ys[xs.index(d)] if d in xs else float('nan'))
        rows.append(row)
    table = tool_utils.markdown_table(['min distance (m)'] + [f'{n} {args.metric}'
                                                              for n in names], rows)
    print(table, flush=True)
    (out_dir / 'iou_vs_distance.md').write_text(table + '\n')
    tool_utils.write_json(out_dir / 'iou_vs_distance.json', dict(metric=args.metric,
                                                                 runs=summary))
    line_plot(series, out_dir / 'iou_vs_distance.png', 'minimum distance from the ego (m)',
              f'IoU ({args.metric}) beyond the distance', title='IoU vs distance', xticks=dists)
    return summary


if __name__ == '__main__':
    main()
