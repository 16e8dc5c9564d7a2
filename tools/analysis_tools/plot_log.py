"""Plot training-log scalars (losses, learning rate, validation metrics) against the iteration.

Usage::

    python tools/analysis_tools/plot_log.py WORK_DIR_OR_SCALARS_JSON [...] [--keys loss lr ...]
        [--labels NAME ...] [--out FILE.png]

Reads what mmengine's ``LocalVisBackend`` (the configs' ``vis_backends``) writes:
``<work_dir>/<timestamp>/vis_data/scalars.json``, one JSON object per logged training
iteration (``{"loss": .., "lr": .., "epoch": 1, "iter": 50, "step": 50}``) or validation
(``{"vehicle/iou@0.50": .., "step": 1}``). For a work dir it takes the newest run (the last
timestamp folder). Draws one panel per key, one curve per input, with matplotlib only (this is
our replacement for mmdet3d's ``tools/analysis_tools/analyze_logs.py``, which needs seaborn).

Training keys are plotted at their ``iter``. Validation keys are plotted at the iteration they
were computed at: mmengine logs them with ``step`` = the epoch in epoch-based runs (whose
training records carry ``epoch``), so such a point sits at the last logged iteration of its
epoch; in iteration-based runs ``step`` is the iteration already. Prints, per run and key, the
number of points and the first, last, min and max values. Default output:
``<work_dir>/training_log.png`` of the first input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils

SCALARS = Path('vis_data') / 'scalars.json'
# bookkeeping fields of every record, not scalars to plot
META_KEYS = ('epoch', 'iter', 'step')


def find_scalars(path: str | Path) -> Path:
    """The scalars.json of a file path, a ``<timestamp>`` folder or a work dir (newest run)."""
    p = Path(path)
    if p.is_file():
        return p
    if not p.is_dir():
        raise FileNotFoundError(f'{p}: no such file or folder')
    if (p / SCALARS).is_file():
        return p / SCALARS
    runs = sorted(p.glob(f'*/{SCALARS.as_posix()}'))  # mmengine's YYYYMMDD_HHMMSS folders
    if not runs:
        raise FileNotFoundError(
            f'no {SCALARS.as_posix()} under {p} (mmengine writes it with vis_backends = '
            "[dict(type='LocalVisBackend')], as configs/_base_/default_runtime.py does)")
    return runs[-1]


def read_scalars(path: str | Path) -> list[dict]:
    """The records of a scalars.json (JSON lines), in file order."""
    p = Path(path)
    records = []
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f'{p}:{n}: not a JSON line ({err})') from None
        if not isinstance(rec, dict) or 'step' not in rec:
            raise ValueError(f'{p}:{n}: expected an mmengine scalars record with "step"')
        records.append(rec)
    if not records:
        raise ValueError(f'{p} holds no records')
    return records


def scalar_keys(records: list[dict]) -> list[str]:
    """Every plottable key of the records, in order of first appearance."""
    keys = {}
    for rec in records:
        for key, value in rec.items():
            if key not in META_KEYS and isinstance(value, (int, float)):
                keys.setdefault(key, None)
    return list(keys)


def series(records: list[dict], key: str) -> tuple[list[float], list[float]]:
    """(iterations, values) of one key; a resumed run's repeated iteration keeps its last value.

    Raises KeyError, naming the available keys, when no record has it."""
    train = [r for r in records if 'iter' in r]
    epoch_end = {}  # epoch -> last logged training iteration of that epoch
    for rec in train:
        if 'epoch' in rec:
            epoch_end[rec['epoch']] = max(epoch_end.get(rec['epoch'], 0), rec['iter'])
    points = {}
    for rec in records:
        if key not in rec:
            continue
        if 'iter' in rec:
            x = rec['iter']
        elif epoch_end:  # validation of an epoch-based run: step is the epoch
            done = [e for e in epoch_end if e <= rec['step']]
            x = epoch_end[max(done)] if done else 0
        else:  # validation of an iteration-based run: step is the iteration
            x = rec['step']
        points[x] = float(rec[key])
    if not points:
        raise KeyError(f'no record has {key!r}; the log has: {", ".join(scalar_keys(records))}')
    xs = sorted(points)
    return xs, [points[x] for x in xs]


def plot(runs: dict[str, list[dict]], keys: list[str], out: Path, dpi: int = 110) -> Path:
    """One panel per key (shared iteration axis), one curve per run, into a PNG."""
    import matplotlib

    matplotlib.use('Agg', force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(keys), 1, figsize=(7.0, 2.6 * len(keys)), sharex=True,
                             squeeze=False)
    for ax, key in zip(axes[:, 0], keys):
        for label, records in runs.items():
            try:
                xs, ys = series(records, key)
            except KeyError:
                continue  # this run lacks the key (main checked that some run has it)
            ax.plot(xs, ys, marker='o' if len(xs) <= 30 else None, markersize=3, label=label)
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
        if len(runs) > 1:
            ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel('iteration')
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description='plot mmengine training-log scalars (scalars.json)')
    p.add_argument('inputs', nargs='+', help='work dirs, run (timestamp) folders or '
                   'scalars.json files')
    p.add_argument('--keys', nargs='+', default=['loss'],
                   help='scalars to plot, one panel each (default: loss); e.g. lr grad_norm '
                   'vehicle/iou@0.50')
    p.add_argument('--labels', nargs='+', help='curve names (default: the work dir names)')
    p.add_argument('--out', help='output PNG (default: <first input>/training_log.png)')
    args = p.parse_args(argv)
    if args.labels and len(args.labels) != len(args.inputs):
        p.error(f'--labels needs {len(args.inputs)} names, got {len(args.labels)}')
    files = [find_scalars(i) for i in args.inputs]
    # <work_dir>/<timestamp>/vis_data/scalars.json -> the work dir's name
    labels = args.labels or [(f.parents[2] if len(f.parents) > 2 else f.parent).name
                             for f in files]
    if len(set(labels)) != len(labels):
        labels = [f'{label} ({i})' for i, label in enumerate(labels)]
    runs = {label: read_scalars(f) for label, f in zip(labels, files)}
    rows = []
    for key in args.keys:
        found = False
        for label, records in runs.items():
            try:
                xs, ys = series(records, key)
            except KeyError:
                continue
            found = True
            finite = [y for y in ys if math.isfinite(y)] or [float('nan')]
            rows.append([label, key, len(xs), ys[0], ys[-1], min(finite), max(finite)])
        if not found:
            available = sorted({k for recs in runs.values() for k in scalar_keys(recs)})
            p.error(f'no input has the key {key!r}; available: {", ".join(available)}')
    first = Path(args.inputs[0])
    out = Path(args.out) if args.out else (first if first.is_dir() else files[0].parent) / \
        'training_log.png'
    plot(runs, args.keys, out)
    print(tool_utils.markdown_table(['run', 'key', 'points', 'first', 'last', 'min', 'max'],
                                    rows), flush=True)
    print(f'wrote {out}')
    return out


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError) as err:
        print(f'plot_log.py: error: {err}', file=sys.stderr)
        sys.exit(2)
