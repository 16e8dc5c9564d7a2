"""The quickstart ablation grid: each setting trained with several seeds by
``tools/quickstart.py``, every run's ``results.json`` collected into one table.

Usage::

    # the whole grid (every setting x seeds 0 1 2), two runs at a time
    python tools/analysis_tools/quickstart_ablation.py --jobs 2 --out-dir docs/benchmarks

    # some settings and seeds; the table keeps the runs recorded before
    python tools/analysis_tools/quickstart_ablation.py --settings gaussianlss lss --seeds 1 2 \\
        --out-dir docs/benchmarks

    # table only (no training): what has run under --work-root, plus the recorded runs
    python tools/analysis_tools/quickstart_ablation.py --collect-only --out-dir docs/benchmarks

A seed ``s`` is both the training seed and the synthetic world the run trains and tests on:
seed 0 is the quickstart's own ``data/nuscenes_synthetic``, seed ``s > 0`` a world generated
with ``tools/dataset_converters/create_synthetic_nuscenes.py --seed s`` into
``data/nuscenes_synthetic_seed<s>`` (``--data-prefix``). Every setting is the quickstart
recipe (``--epochs`` epochs, 16 by default) with one change (``SETTINGS``; ``--list`` prints
them). Run ``<setting>/seed<s>`` trains in ``WORK_ROOT/<setting>/seed<s>`` (log in
``quickstart.log``, the command and the machine in ``ablation_run.json``); a run whose
``results.json`` exists is not trained again (unless ``--retrain``).

Writes into ``--out-dir`` (default: the work root) ``quickstart_ablation.json`` (every run:
setting, seed, held-out vehicle IoU, the depth-vs-LiDAR summary, the final retained fraction
of Gaussians, wall time, CPU, commit) and ``quickstart_ablation.md`` (per setting the mean and
range over its seeds and its IoU minus ``gaussianlss``'s on the same seeds; then GaussianLSS
against LSS and each method's gain from twice the epochs, seed by seed (``COMPARISONS``); then
every run, then the runs of the grid not yet done). Runs already in that JSON are kept, so a
grid can be filled over several sessions or machines; a run collected again replaces its
record. Numbers from different CPUs are not comparable to the bit (docs/benchmarks/quickstart.md,
"What a number depends on"): the table names each run's CPU.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils
from projects.GaussianLSS.gaussianlss_tools.benchmark_utils import machine

REPO_ROOT = Path(__file__).resolve().parents[2]
QUICKSTART = REPO_ROOT / 'tools' / 'quickstart.py'
plot_log = tool_utils.load_tool(Path(__file__).with_name('plot_log.py'))
RESULTS_JSON = 'quickstart_ablation.json'
RESULTS_MD = 'quickstart_ablation.md'
RUN_INFO = 'ablation_run.json'
IOU_KEY = 'vehicle/iou@0.50'
GLSS, LSS = 'GaussianLSSTransform', 'LSSBaselineTransform'


@dataclass(frozen=True)
class Setting:
    """One row of the grid: the quickstart with ``view_transform``, these config overrides
    and ``epochs_factor`` times the base epochs."""
    what: str
    view_transform: str = GLSS
    options: dict = field(default_factory=dict)
    epochs_factor: int = 1


_VT = 'model.view_transform.'
#: in the order they run (a partial grid has its first settings complete)
SETTINGS: dict[str, Setting] = {
    'gaussianlss': Setting('GaussianLSS, the quickstart recipe (alpha blending, 3 scales, k 0.5, '
                           'opacity threshold 0.01, 32 depth bins)'),
    'lss': Setting('LSS baseline, the same recipe', LSS),
    'sum_blend': Setting("GaussianLSS, 'sum' blending instead of 'alpha'",
                         options={_VT + 'blend': 'sum'}),
    'single_scale': Setting('GaussianLSS, one 96x96 render instead of 24/48/96',
                            options={_VT + 'bev_scales': (96, )}),
    'lss_3_scales': Setting("LSS baseline with GaussianLSS's three renders 24/48/96 (pooled "
                            'per scale, fused the same way) instead of one 96x96', LSS,
                            options={_VT + 'bev_scales': (24, 48, 96)}),
    'opacity_thr_0': Setting('GaussianLSS, opacity threshold 0 (every Gaussian splatted)',
                             options={_VT + 'opacity_threshold': 0.0}),
    'opacity_prior_0.1': Setting('GaussianLSS, opacities start at 0.1 (opacity branch bias '
                                 'logit(0.1)) instead of ~0.5',
                                 options={_VT + 'opacity_prior': 0.1}),
    'k_1': Setting('GaussianLSS, error tolerance k = 1', options={_VT + 'error_tolerance': 1.0}),
    'k_2': Setting('GaussianLSS, error tolerance k = 2', options={_VT + 'error_tolerance': 2.0}),
    'bins_64': Setting('GaussianLSS, 64 depth bins instead of 32',
                       options={_VT + 'num_depth_bins': 64}),
    'gaussianlss_2x': Setting('GaussianLSS, twice the epochs', epochs_factor=2),
    'lss_2x': Setting('LSS baseline, twice the epochs', LSS, epochs_factor=2),
}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description='the quickstart ablation grid over seeds')
    p.add_argument('--settings', nargs='+', default=list(SETTINGS), metavar='NAME',
                   help='settings to run (default: all; --list names them)')
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2],
                   help='training seeds = synthetic worlds (default 0 1 2)')
    p.add_argument('--epochs', type=int, default=None,
                   help='base epochs of every run (default: the quickstart config, 16)')
    p.add_argument('--preset', default='default', choices=['tiny', 'default'],
                   help='preset of the generated worlds (tiny: a smoke test)')
    p.add_argument('--data-prefix', default='data/nuscenes_synthetic',
                   help='seed 0 trains on this root, seed s on <prefix>_seed<s>')
    p.add_argument('--work-root', default='work_dirs/quickstart_ablation',
                   help='runs go to WORK_ROOT/<setting>/seed<s>')
    p.add_argument('--out-dir', default=None,
                   help='where quickstart_ablation.{json,md} go (default: the work root)')
    p.add_argument('--jobs', type=int, default=1,
                   help='runs at a time (each uses one torch thread and one data worker)')
    p.add_argument('--collect-only', action='store_true', help='never train, only collect')
    p.add_argument('--retrain', action='store_true', help='train even if results.json exists')
    p.add_argument('--list', action='store_true', help='print the settings and exit')
    args = p.parse_args(argv)
    unknown = [s for s in args.settings if s not in SETTINGS]
    if unknown:
        p.error(f'unknown settings {unknown}; known: {list(SETTINGS)}')
    if any(s < 0 for s in args.seeds):
        p.error(f'seeds must be >= 0, got {args.seeds}')
    if args.jobs < 1:
        p.error(f'--jobs must be >= 1, got {args.jobs}')
    return args


def data_root(prefix: str | Path, seed: int) -> Path:
    return Path(prefix if seed == 0 else f'{prefix}_seed{seed}')


def run_dir(work_root: str | Path, setting: str, seed: int) -> Path:
    return Path(work_root) / setting / f'seed{seed}'


def quickstart_args(setting: str, seed: int, args: argparse.Namespace) -> list[str]:
    """The ``tools/quickstart.py`` command line of one run."""
    s = SETTINGS[setting]
    cmd = ['--data-root', str(data_root(args.data_prefix, seed)),
           '--work-dir', str(run_dir(args.work_root, setting, seed)),
           '--seed', str(seed), '--view-transform', s.view_transform, '--preset', args.preset]
    if args.epochs is not None or s.epochs_factor != 1:
        base = args.epochs if args.epochs is not None else _config_epochs(s.view_transform)
        cmd += ['--epochs', str(base * s.epochs_factor)]
    if s.options:
        cmd += ['--cfg-options', *tool_utils.cfg_option_strings(s.options)]
    return cmd


def _config_epochs(view_transform: str) -> int:
    from mmengine.config import Config

    CONFIGS = tool_utils.load_tool(QUICKSTART).CONFIGS
    return int(Config.fromfile(str(CONFIGS[view_transform])).train_cfg.max_epochs)


def git_commit() -> str | None:
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=REPO_ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=REPO_ROOT, capture_output=True, text=True).stdout.strip()
        return out + ('+dirty' if dirty else '')
    except (OSError, subprocess.CalledProcessError):
        return None


def prepare_worlds(seeds: list[int], args: argparse.Namespace) -> None:
    """Generate and convert every seed's world first, one at a time: runs of the same seed
    share it and must not write it concurrently."""
    prepare_data = tool_utils.load_tool(QUICKSTART).prepare_data
    for seed in seeds:
        prepare_data(data_root(args.data_prefix, seed).resolve(), args.preset, None, seed)


def train_one(setting: str, seed: int, args: argparse.Namespace) -> Path:
    """Run the quickstart of ``setting``/``seed``; its log goes to ``quickstart.log``."""
    work = run_dir(args.work_root, setting, seed)
    work.mkdir(parents=True, exist_ok=True)
    qs_args = quickstart_args(setting, seed, args)
    cmd = [sys.executable, str(REPO_ROOT / 'tools' / 'quickstart.py'), *qs_args]
    tool_utils.write_json(work / RUN_INFO, dict(
        setting=setting, seed=seed, command=shlex.join(['tools/quickstart.py', *qs_args]),
        commit=git_commit(), machine=machine(), started=time.strftime('%Y-%m-%d %H:%M:%S')))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO_ROOT), *filter(None, [os.environ.get('PYTHONPATH')])]))
    print(f'[quickstart_ablation] {setting}/seed{seed}: training ({work / "quickstart.log"})',
          flush=True)
    with open(work / 'quickstart.log', 'w') as log:
        # relative paths (work dir, data root) are the caller's: same cwd
        proc = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise RuntimeError(f'{setting}/seed{seed} failed (exit {proc.returncode}); the end of '
                           f'{work / "quickstart.log"} says why')
    return work


def final_scalar(work: Path, key: str) -> float | None:
    """The last logged value of a training scalar (the newest ``vis_data/scalars.json``)."""
    values = [r[key] for r in plot_log.read_scalars(plot_log.find_scalars(work)) if key in r]
    return values[-1] if values else None


def collect_run(work: Path) -> dict | None:
    """The record of a finished run (None when ``results.json`` is missing)."""
    res_path = work / 'results.json'
    if not res_path.is_file():
        return None
    res = json.loads(res_path.read_text())
    info_path = work / RUN_INFO
    if not info_path.is_file():
        raise FileNotFoundError(f'{info_path} is missing: {work} was not trained by this tool, '
                                f'so its setting, seed and machine are unknown')
    info = json.loads(info_path.read_text())
    depth = res.get('depth_uncertainty') or {}
    return dict(
        setting=info['setting'], seed=info['seed'], view_transform=res['view_transform'],
        epochs=res['epochs'], iou=res['metrics'][IOU_KEY],
        iou_max=res['metrics'].get('vehicle/iou_max'),
        abs_rel=depth.get('abs_rel'), coverage_k1=depth.get('coverage_k1'),
        ause=depth.get('ause'), rmse=depth.get('rmse'),
        retained_fraction=final_scalar(work, 'vt_retained_fraction'),
        train_min=res['times']['train_s'] / 60, load_average=res.get('load_average'),
        cpu=info['machine']['cpu'], cpu_capability=info['machine']['cpu_capability'],
        commit=info.get('commit'), command=info['command'], started=info.get('started'),
        note=info.get('note'))


def merge(recorded: list[dict], collected: list[dict]) -> list[dict]:
    """Recorded runs with the collected ones replacing those of the same setting and seed,
    in grid order."""
    runs = {(r['setting'], r['seed']): r for r in recorded}
    runs.update({(r['setting'], r['seed']): r for r in collected})
    order = {name: i for i, name in enumerate(SETTINGS)}
    return sorted(runs.values(), key=lambda r: (order.get(r['setting'], len(order)), r['seed']))


def _stats(values: list[float | None]) -> tuple[float, float, float] | None:
    values = [v for v in values if v is not None]
    if not values:
        return None
    return statistics.fmean(values), min(values), max(values)


def _seed_differences(runs: list[dict], a: str, b: str) -> dict[int, float]:
    """``{seed: IoU of a minus IoU of b}`` over the seeds both settings have run (the same
    world and training seed), which removes the spread between worlds."""
    iou = {(r['setting'], r['seed']): r['iou'] for r in runs}
    return {seed: value - iou[(b, seed)] for (name, seed), value in sorted(iou.items())
            if name == a and (b, seed) in iou}


#: the setting every other one is compared with, seed by seed
REFERENCE = 'gaussianlss'


def summarise(runs: list[dict]) -> list[dict]:
    """Per setting: its seeds, (mean, min, max) of every metric, and of ``iou_delta``: its IoU
    minus the ``REFERENCE`` setting's IoU on the same seed (``_seed_differences``)."""
    rows = []
    for name in dict.fromkeys(r['setting'] for r in runs):
        mine = [r for r in runs if r['setting'] == name]
        deltas = list(_seed_differences(runs, name, REFERENCE).values())
        rows.append(dict(setting=name, seeds=sorted(r['seed'] for r in mine),
                         **{k: _stats([r[k] for r in mine])
                            for k in ('iou', 'abs_rel', 'coverage_k1', 'ause',
                                      'retained_fraction', 'train_min')},
                         iou_delta=None if name == REFERENCE else _stats(deltas),
                         paired_seeds=0 if name == REFERENCE else len(deltas)))
    return rows


#: (a, b, what they share): a's IoU minus b's, seed by seed. The first two put the methods'
#: recipes side by side at the same budget, the next two at the same BEV grids; the last two
#: are what twice the budget gains each method.
COMPARISONS: list[tuple[str, str, str]] = [
    ('gaussianlss', 'lss', "each method's recipe, 16 epochs"),
    ('gaussianlss_2x', 'lss_2x', "each method's recipe, 32 epochs (equal budget, doubled)"),
    ('single_scale', 'lss', 'one 96x96 grid each, 16 epochs'),
    ('gaussianlss', 'lss_3_scales', 'three grids 24/48/96 each, 16 epochs'),
    ('gaussianlss_2x', 'gaussianlss', 'GaussianLSS: 32 epochs minus 16'),
    ('lss_2x', 'lss', 'LSS: 32 epochs minus 16'),
]


def paired_differences(runs: list[dict],
                       comparisons: list[tuple[str, str, str]] = COMPARISONS) -> list[dict]:
    """Per comparison ``(a, b, what)``: ``per_seed`` (``_seed_differences``) and the (mean,
    min, max) of those (None before both share a seed)."""
    rows = []
    for a, b, what in comparisons:
        per_seed = _seed_differences(runs, a, b)
        rows.append(dict(a=a, b=b, what=what, per_seed=per_seed,
                         stats=_stats(list(per_seed.values()))))
    return rows


def _mean_range(st, scale: float = 1.0, digits: int = 3, signed: bool = False) -> str:
    if st is None:
        return '-'
    mean, lo, hi = (v * scale for v in st)
    f = f'{"+" if signed else ""}.{digits}f'
    if lo == hi:
        return f'{mean:{f}}'
    return f'{mean:{f}} [{lo:{f}}, {hi:{f}}]'


def _value(v, scale: float = 1.0, digits: int = 3) -> str:
    return '-' if v is None else f'{v * scale:.{digits}f}'


def markdown(runs: list[dict], missing: list[tuple[str, int]]) -> str:
    """The per-setting summary, the ``COMPARISONS`` seed by seed, every run, and the grid's
    runs not yet done."""
    what = {name: s.what for name, s in SETTINGS.items()}
    summary = tool_utils.markdown_table(
        ['setting', 'seeds', 'vehicle IoU@0.50, mean [min, max]',
         f'IoU minus {REFERENCE} (same seed)', 'AbsRel',
         'coverage at 1 sigma (%)', 'AUSE', 'retained Gaussians', 'train (min)', 'what'],
        [[r['setting'], ' '.join(map(str, r['seeds'])), _mean_range(r['iou'], digits=4),
          '-' if r['iou_delta'] is None else
          f'{_mean_range(r["iou_delta"], digits=4, signed=True)} (n={r["paired_seeds"]})',
          _mean_range(r['abs_rel'], digits=2), _mean_range(r['coverage_k1'], 100, 1),
          _mean_range(r['ause'], digits=2), _mean_range(r['retained_fraction'], digits=2),
          _mean_range(r['train_min'], digits=1), what.get(r['setting'], '?')]
         for r in summarise(runs)])
    every = tool_utils.markdown_table(
        ['setting', 'seed', 'epochs', 'IoU@0.50', 'AbsRel', 'coverage (%)', 'AUSE',
         'retained', 'train (min)', 'load', 'CPU (torch kernels)', 'commit'],
        [[r['setting'], r['seed'], r['epochs'], _value(r['iou'], digits=4),
          _value(r['abs_rel'], digits=2), _value(r['coverage_k1'], 100, 1),
          _value(r['ause'], digits=2), _value(r['retained_fraction'], digits=2),
          _value(r['train_min'], digits=1),
          '-' if not r.get('load_average') else f'{r["load_average"][0]:.1f}',
          f'{r["cpu"]} ({r["cpu_capability"]})', (r.get('commit') or '-')[:12]]
         for r in runs])
    seeds = sorted({r['seed'] for r in runs})
    pairs = tool_utils.markdown_table(
        ['a minus b', 'what they share', *(f'seed {s}' for s in seeds), 'mean [min, max]'],
        [[f'{p["a"]} - {p["b"]}', p['what'],
          *('-' if s not in p['per_seed'] else f'{p["per_seed"][s]:+.4f}' for s in seeds),
          _mean_range(p['stats'], digits=4, signed=True)]
         for p in paired_differences(runs)])
    parts = ['# Quickstart ablation grid', '',
             'Written by `tools/analysis_tools/quickstart_ablation.py` from each run\'s '
             '`results.json`. Held-out (mini_val) vehicle IoU at threshold 0.50; depth vs '
             'LiDAR of the same scenes; "retained": the fraction of Gaussians above the '
             'opacity threshold at the last training iteration; "load": the 1-min load '
             'average at the end of the run. A seed is the training seed and the synthetic '
             'world.', '', '## Per setting', '', summary, '',
             '## Side by side, seed by seed', '',
             'IoU@0.50 of a minus that of b on the same seed; "-": not both run yet.', '',
             pairs, '', '## Every run', '', every]
    if missing:
        parts += ['', '## Not run yet', '',
                  ', '.join(f'{name}/seed{seed}' for name, seed in missing)]
    return '\n'.join(parts) + '\n'


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    if args.list:
        for name, s in SETTINGS.items():
            print(f'{name:18s} {s.what}')
        return []
    out_dir = Path(args.out_dir or args.work_root)
    grid = [(name, seed) for name in args.settings for seed in args.seeds]
    todo = [] if args.collect_only else [
        (name, seed) for name, seed in grid
        if args.retrain or not (run_dir(args.work_root, name, seed) / 'results.json').is_file()]
    failures = []
    if todo:
        prepare_worlds(sorted({seed for _, seed in todo}), args)
        with ThreadPoolExecutor(args.jobs) as pool:
            futures = {pool.submit(train_one, name, seed, args): (name, seed)
                       for name, seed in todo}
            for fut, (name, seed) in futures.items():
                try:
                    fut.result()
                except RuntimeError as e:
                    failures.append(str(e))
                    print(f'[quickstart_ablation] {e}', file=sys.stderr, flush=True)
    collected = [r for r in (collect_run(d) for d in sorted(Path(args.work_root).glob('*/seed*')))
                 if r is not None]
    json_path = out_dir / RESULTS_JSON
    recorded = json.loads(json_path.read_text())['runs'] if json_path.is_file() else []
    runs = merge(recorded, collected)
    done = {(r['setting'], r['seed']) for r in runs}
    missing = [(n, s) for n in SETTINGS for s in sorted({0, 1, 2} | set(args.seeds))
               if (n, s) not in done]
    tool_utils.write_json(json_path, dict(iou_metric=IOU_KEY, runs=runs))
    md = markdown(runs, missing)
    (out_dir / RESULTS_MD).write_text(md)
    print(md)
    print(f'[quickstart_ablation] {len(runs)} runs in {json_path} and {out_dir / RESULTS_MD}')
    if failures:
        raise SystemExit(f'{len(failures)} runs failed: ' + '; '.join(failures))
    return runs


if __name__ == '__main__':
    main()
