"""The k sweep (error tolerance: each Gaussian spans mu +- k sigma): train + test each
configuration, or collect finished runs, into one IoU table and a plot.

Usage::

    # the paper's sweep configs, each trained and tested in WORK_ROOT/<config name>
    python tools/analysis_tools/k_sweep.py configs/gaussianlss/*_k*.py --work-root work_dirs/k_sweep

    # one base config with k overridden (work dirs WORK_ROOT/<name>_k<k>)
    python tools/analysis_tools/k_sweep.py CONFIG --ks 0.5 1.0 2.0 --work-root DIR \\
        [--cfg-options ..]

    # collect only (no training): the same command with --collect-only, or any work dirs
    python tools/analysis_tools/k_sweep.py --work-dirs DIR1 DIR2 ... --out-dir DIR

A run's result is ``<work dir>/k_sweep_result.json`` (config, k, test metrics), written after
its test; runs that have one are not trained again (unless ``--retrain``). Work dirs of other
trainings are collected from their newest evaluation log (``*/vis_data/scalars.json`` of a
training with validation, or the ``<timestamp>/<timestamp>.json`` of a test) and k from the
config mmengine dumped into the work dir. Writes ``k_sweep.json``, ``k_sweep.md`` and
``k_sweep.png`` (IoU against k) into ``--out-dir`` (default: the work root) and prints the
table.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils

REPO_ROOT = Path(__file__).resolve().parents[2]
RESULT = 'k_sweep_result.json'


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='k sweep: IoU against the error tolerance k')
    p.add_argument('configs', nargs='*', help='configs of the sweep (or one base with --ks)')
    p.add_argument('--ks', type=float, nargs='+', help='k values for one base config')
    p.add_argument('--work-root', help='parent of the runs\' work dirs')
    p.add_argument('--work-dirs', nargs='+', help='collect these finished work dirs')
    p.add_argument('--collect-only', action='store_true', help='never train, only collect')
    p.add_argument('--retrain', action='store_true', help='train even if a result exists')
    p.add_argument('--metrics', nargs='+', default=None,
                   help='metric keys of the table/plot (default: every <class>/iou_max)')
    p.add_argument('--out-dir', help='where k_sweep.{json,md,png} go (default: work root)')
    p.add_argument('--cfg-options', nargs='+', action=DictAction,
                   help='overrides for every run (e.g. a shorter schedule)')
    args = p.parse_args(argv)
    if args.work_dirs and (args.configs or args.ks):
        p.error('give either configs (with --work-root) or --work-dirs')
    if not args.work_dirs:
        if not args.configs:
            p.error('no configs and no --work-dirs')
        if not args.work_root:
            p.error('--work-root is needed with configs')
        if args.ks and len(args.configs) != 1:
            p.error('--ks needs exactly one base config')
    if not (args.out_dir or args.work_root):
        p.error('--out-dir is needed with --work-dirs')
    return args


def _load_tool(name: str):
    """tools/<name>.py as a module (:func:`tool_utils.load_tool`)."""
    return tool_utils.load_tool(REPO_ROOT / 'tools' / f'{name}.py')


def config_k(config: str | Path, options: dict | None = None) -> float:
    """``model.view_transform.error_tolerance`` of a config (default of the transform: 0.5)."""
    from mmengine.config import Config

    cfg = Config.fromfile(str(config))
    if options:
        cfg.merge_from_dict(options)
    vt = cfg.model.get('view_transform', {})
    if vt.get('type') != 'GaussianLSSTransform':
        raise ValueError(f'{config}: model.view_transform.type is {vt.get("type")!r}, the k '
                         'sweep needs GaussianLSSTransform')
    return float(vt.get('error_tolerance', 0.5))


def train_and_test(config: str, k: float | None, work_dir: Path, options: dict) -> dict:
    """Train ``config`` into ``work_dir``, test its last checkpoint, write the result file."""
    opts = dict(options)
    if k is not None:
        opts['model.view_transform.error_tolerance'] = k
    k_value = config_k(config, opts)
    train, test = _load_tool('train'), _load_tool('test')
    # mmengine keeps one Visualizer per name in the process: a fixed name (the configs' is
    # 'visualizer') would send every later run's scalars into the first run's log dir
    stamp = time.strftime('%Y%m%d_%H%M%S')
    opts.setdefault('visualizer.name', f'k_sweep_{work_dir.name}_{stamp}_train')
    t0 = time.perf_counter()
    train.main([config, '--work-dir', str(work_dir), '--cfg-options',
                *tool_utils.cfg_option_strings(opts)])
    train_s = time.perf_counter() - t0
    ckpts = sorted(work_dir.glob('epoch_*.pth'), key=lambda p: int(p.stem.split('_')[1]))
    if not ckpts:
        ckpts = sorted(work_dir.glob('iter_*.pth'), key=lambda p: int(p.stem.split('_')[1]))
    if not ckpts:
        raise FileNotFoundError(f'training {config} wrote no checkpoint into {work_dir}')
    t0 = time.perf_counter()
    opts['visualizer.name'] = f'k_sweep_{work_dir.name}_{stamp}_test'
    test_args = [config, str(ckpts[-1]), '--work-dir', str(work_dir / 'test'),
                 '--cfg-options', *tool_utils.cfg_option_strings(opts)]
    metrics = test.main(test_args)
    result = dict(config=str(config), k=k_value, metrics=metrics, checkpoint=str(ckpts[-1]),
                  train_s=train_s, test_s=time.perf_counter() - t0)
    tool_utils.write_json(work_dir / RESULT, result)
    return result


def collect(work_dir: Path) -> dict:
    """The result of a finished work dir (see the module docstring)."""
    if (work_dir / RESULT).is_file():
        return json.loads((work_dir / RESULT).read_text())
    # training logs (val scalars) and test logs (<timestamp>/<timestamp>.json), newest first
    logs = list(work_dir.glob('**/vis_data/scalars.json')) + [
        p for p in work_dir.glob('**/*.json') if p.stem == p.parent.name]
    logs = sorted(set(logs), key=lambda p: p.stat().st_mtime)
    metrics = None
    for path in reversed(logs):
        for line in reversed(path.read_text().splitlines()):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if not isinstance(rec, dict):
                continue
            if any(key.endswith('/iou_max') for key in rec):
                metrics = {key: v for key, v in rec.items() if '/iou' in key}
                break
        if metrics:
            break
    if metrics is None:
        raise FileNotFoundError(f'{work_dir}: no {RESULT} and no evaluation in its logs '
                                '(*/vis_data/scalars.json, <timestamp>/<timestamp>.json)')
    configs = sorted(work_dir.glob('*.py'), key=lambda p: p.stat().st_mtime)
    if not configs:
        raise FileNotFoundError(f'{work_dir}: no dumped config (*.py) to read k from')
    return dict(config=str(configs[0]), k=config_k(configs[0]), metrics=metrics,
                checkpoint=None)


def report(results: list[dict], metrics: list[str] | None, out_dir: Path) -> dict:
    """Table (printed, Markdown file), JSON and PNG of the collected runs (sorted by k)."""
    from projects.GaussianLSS.gaussianlss_tools.plots import line_plot

    results = sorted(results, key=lambda r: r['k'])
    if metrics is None:
        metrics = sorted({key for r in results for key in r['metrics']
                          if key.endswith('/iou_max')})
    if not metrics:
        raise ValueError('no <class>/iou_max metric in the results; pass --metrics')
    rows = [[f"{r['k']:g}", Path(r['config']).stem] +
            [r['metrics'].get(m, float('nan')) for m in metrics] + [r.get('work_dir', '')]
            for r in results]
    table = tool_utils.markdown_table(['k', 'config', *metrics, 'work dir'], rows)
    print(table, flush=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / 'k_sweep.md').write_text(table + '\n')
    summary = dict(metrics=metrics, runs=results)
    tool_utils.write_json(out_dir / 'k_sweep.json', summary)
    ks = [r['k'] for r in results]
    series = {m: (ks, [r['metrics'].get(m, math.nan) for r in results]) for m in metrics}
    line_plot(series, out_dir / 'k_sweep.png', 'error tolerance k (Gaussian spans mu +- k sigma)',
              'IoU', title='k sweep', xticks=ks)
    return summary


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    options = dict(args.cfg_options or {})
    results = []
    if args.work_dirs:
        for d in args.work_dirs:
            r = collect(Path(d))
            r['work_dir'] = str(d)
            results.append(r)
        out_dir = Path(args.out_dir)
    else:
        root = Path(args.work_root)
        if args.ks:
            stem = Path(args.configs[0]).stem
            entries = [(args.configs[0], k, root / f'{stem}_k{k:g}') for k in args.ks]
        else:
            entries = [(c, None, root / Path(c).stem) for c in args.configs]
        for config, k, work_dir in entries:
            done = (work_dir / RESULT).is_file()
            if args.collect_only or (done and not args.retrain):
                r = collect(work_dir)
            else:
                r = train_and_test(config, k, work_dir, options)
            r['work_dir'] = str(work_dir)
            results.append(r)
        out_dir = Path(args.out_dir or root)
    return report(results, args.metrics, out_dir)


if __name__ == '__main__':
    main()
