"""Plot the fraction of Gaussians the opacity threshold retains, per training epoch.

Usage::

    python tools/analysis_tools/plot_retained_gaussians.py WORK_DIR_OR_JSONL [...] [--labels ...]
        [--out FILE.png]

Reads the JSON lines that :class:`GaussianLSSRetainedGaussiansHook` writes
(``<work_dir>/retained_gaussians.jsonl``; add the hook with
``custom_hooks = [dict(type='GaussianLSSRetainedGaussiansHook')]``), plots the mean retained
fraction (left axis, %) and, for one run, the retained Gaussians per sample (right axis)
against the epoch, and prints the table. Default output: ``retained_gaussians.png`` beside
the first file.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils

FILE = 'retained_gaussians.jsonl'


def read_records(path: str | Path) -> list[dict]:
    """The hook's records of a work dir or JSON lines file, one per epoch (the last record of
    an epoch wins when a resumed run wrote it twice), sorted by epoch."""
    p = Path(path)
    if p.is_dir():
        p = p / FILE
    if not p.is_file():
        raise FileNotFoundError(f'{p} not found (train with custom_hooks=[dict(type='
                                "'GaussianLSSRetainedGaussiansHook')])")
    by_epoch = {}
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        rec = json.loads(line)
        for key in ('epoch', 'retained_fraction'):
            if key not in rec:
                raise KeyError(f'{p}:{n}: record without {key!r}')
        by_epoch[int(rec['epoch'])] = rec
    if not by_epoch:
        raise ValueError(f'{p} holds no records')
    return [by_epoch[e] for e in sorted(by_epoch)]


def main(argv: list[str] | None = None) -> Path:
    from projects.GaussianLSS.gaussianlss_tools.plots import line_plot

    p = argparse.ArgumentParser(description='plot the retained-Gaussian fraction per epoch')
    p.add_argument('inputs', nargs='+', help='work dirs or retained_gaussians.jsonl files')
    p.add_argument('--labels', nargs='+', help='curve names (default: the folder names)')
    p.add_argument('--out', help='output PNG')
    args = p.parse_args(argv)
    labels = args.labels or [(Path(i) if Path(i).is_dir() else Path(i).parent).name
                             for i in args.inputs]
    if len(labels) != len(args.inputs):
        p.error(f'--labels needs {len(args.inputs)} names')
    runs = {label: read_records(i) for label, i in zip(labels, args.inputs)}
    series = {f'{label} retained %': ([r['epoch'] for r in recs],
                                      [100 * r['retained_fraction'] for r in recs])
              for label, recs in runs.items()}
    secondary = None
    if len(runs) == 1:
        (label, recs), = runs.items()
        secondary = {f'{label} retained per sample': (
            [r['epoch'] for r in recs], [r.get('retained_per_sample', float('nan'))
                                         for r in recs])}
    first = Path(args.inputs[0])
    out = Path(args.out) if args.out else (first if first.is_dir() else first.parent) / \
        'retained_gaussians.png'
    epochs = sorted({e for xs, _ in series.values() for e in xs})
    line_plot(series, out, 'epoch', 'Gaussians retained by the opacity threshold (%)',
              title='retained Gaussians during training', secondary=secondary,
              secondary_label='Gaussians per sample', xticks=epochs)
    rows = [[label, r['epoch'], 100 * r['retained_fraction'],
             r.get('retained_per_sample', float('nan')),
             r.get('gaussians_per_sample', float('nan')), r.get('opacity_threshold', '')]
            for label, recs in runs.items() for r in recs]
    print(tool_utils.markdown_table(['run', 'epoch', 'retained %', 'retained / sample',
                                     'candidates / sample', 'threshold'], rows), flush=True)
    print(f'wrote {out}')
    return out


if __name__ == '__main__':
    main()
