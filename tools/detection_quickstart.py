"""The three CPU-sized detectors trained at one budget on the synthetic nuScenes, with NDS/mAP.

Usage::

    python tools/detection_quickstart.py [--data-root data/nuscenes_synthetic] [--work-dir
        work_dirs/detection_quickstart] [--epochs N] [--seed S] [--detectors NAME ...]
        [--train-on-eval] [--threads N] [--config FILE] [--cfg-options key=value ...]

The detectors (``configs/quickstart/``) share the backbone (RegNetX-200MF, random init), the
96x256 images, the 32-channel image features and the data pipeline; they differ in what
follows the image features and in their schedules:

* ``bevdet``: GaussianLSS, a SECOND BEV encoder and mmdet3d's CenterHead
  (``bevdet_quickstart_cpu.py``; with class-balanced sampling: ``--config
  configs/quickstart/bevdet_cbgs_quickstart_cpu.py``, 10 epochs of 455 iterations);
* ``bevformer``: the same BEV encoder and the BEVFormer-style query head
  (``bevformer_quickstart_cpu.py``);
* ``official``: the authors' detector shrunk (their lifting options, no BEV encoder,
  ``GaussianLSSSparseQueryHead``; ``official_quickstart_cpu.py``).

Each one trains on mini_train for its config's epochs (40 epochs of 160 samples at batch 2 =
3,200 iterations) or for ``--epochs`` epochs, then the test loop evaluates the trained
weights (an EMA config's averaged ones, as ``tools/test.py`` scores its checkpoint) on the
held-out mini_val scenes with mmdet3d's ``NuScenesMetric`` (the devkit's NDS and mAP). The
dataset is generated and converted first when ``--data-root`` has none (as
``tools/quickstart.py``). Written into ``--work-dir``: one folder per detector (its config,
log, checkpoint, ``results_nusc.json``) and ``results.json`` with every metric and wall time;
the table is printed at the end. ``--config`` trains another config in the place of the one
detector given to ``--detectors`` (e.g. ``configs/quickstart/bevdet_cbgs_quickstart_cpu.py``).
"""
from __future__ import annotations

import os

# one OpenMP / OpenBLAS thread outside torch's own pool, set before numpy and torch load (why:
# tools/quickstart.py)
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from projects.GaussianLSS.gaussianlss_tools import tool_utils  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
_quickstart = tool_utils.load_tool(REPO_ROOT / 'tools' / 'quickstart.py')
load_cfg, prepare_data = _quickstart.load_cfg, _quickstart.prepare_data
test_after_training = _quickstart.test_after_training

DETECTORS = {
    'bevdet': REPO_ROOT / 'configs/quickstart/bevdet_quickstart_cpu.py',
    'bevformer': REPO_ROOT / 'configs/quickstart/bevformer_quickstart_cpu.py',
    'official': REPO_ROOT / 'configs/quickstart/official_quickstart_cpu.py',
}
METRIC = 'NuScenes metric/pred_instances_3d_NuScenes/'
NDS_KEY = METRIC + 'NDS'
MAP_KEY = METRIC + 'mAP'
# printed next to NDS and mAP: the car AP at 2 m and the mean translation/orientation errors
EXTRA = {'car AP@2m': 'car_AP_dist_2.0', 'mATE': 'mATE', 'mAOE': 'mAOE'}


def log(msg: str) -> None:
    print(f'[detection_quickstart {time.strftime("%H:%M:%S")}] {msg}', flush=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--data-root', default='data/nuscenes_synthetic',
                   help='synthetic nuScenes root (generated when absent)')
    p.add_argument('--work-dir', default='work_dirs/detection_quickstart')
    p.add_argument('--epochs', type=int, default=None,
                   help="epochs for every detector (default: each config's own)")
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--detectors', nargs='+', default=list(DETECTORS), choices=list(DETECTORS))
    p.add_argument('--train-on-eval', action='store_true',
                   help='train on the evaluation frames themselves (mini_val): the check that a '
                        'detector can memorise what it is scored on')
    p.add_argument('--threads', type=int, default=1,
                   help='torch intra-op threads of the main process (see tools/quickstart.py)')
    p.add_argument('--config', default=None,
                   help="a config to train instead of the detector's own (one detector only)")
    p.add_argument('--cfg-options', nargs='+', action=DictAction,
                   help='overrides applied to every detector')
    args = p.parse_args(argv)
    if (args.epochs is not None and args.epochs < 1) or args.threads < 1:
        p.error(f'--epochs and --threads must be >= 1 (got {args.epochs}, {args.threads})')
    if args.config is not None:
        if len(args.detectors) != 1:
            p.error(f'--config replaces the config of one detector: give one to --detectors '
                    f'(got {args.detectors})')
        if not Path(args.config).is_file():
            p.error(f'--config {args.config}: no such file')
    return args


def config_path(name: str, args: argparse.Namespace) -> Path:
    """The detector's config, or ``--config``."""
    return Path(args.config).resolve() if args.config else DETECTORS[name]


def shown(path: Path) -> str:
    """``path`` relative to the repository when inside it."""
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)


def run_one(name: str, args: argparse.Namespace, root: Path, work_dir: Path) -> dict:
    from mmengine.runner import Runner

    config = config_path(name, args)
    cfg = load_cfg(config, root, work_dir, seed=args.seed, epochs=args.epochs,
                   cfg_options=args.cfg_options)
    if args.train_on_eval:
        train_set = cfg.train_dataloader.dataset
        while 'dataset' in train_set:  # a wrapper (GaussianLSSCBGSDataset): the frames inside
            train_set = train_set.dataset
        train_set.ann_file = cfg.val_dataloader.dataset.ann_file
    # evaluated once, by the test loop below (the train loop would also validate after its
    # last epoch, whatever val_interval says)
    cfg.val_cfg = cfg.val_dataloader = cfg.val_evaluator = None
    cfg.dump(str(work_dir / 'config.py'))
    epochs = cfg.train_cfg.max_epochs
    log(f'{name}: training for {epochs} epochs ({shown(config)}) ...')
    t = time.perf_counter()
    runner = Runner.from_cfg(cfg)
    runner.train()
    train_s = time.perf_counter() - t
    iters = runner.train_loop.iter
    log(f'{name}: evaluating on mini_val ...')
    t = time.perf_counter()
    metrics = {k: float(v) for k, v in test_after_training(runner).items()}
    test_s = time.perf_counter() - t
    missing = [k for k in (NDS_KEY, MAP_KEY) if k not in metrics]
    if missing:
        raise KeyError(f'{name}: the test metrics have no {missing}; got {sorted(metrics)}')
    params = sum(p.numel() for p in runner.model.parameters())
    return dict(config=shown(config), nds=metrics[NDS_KEY],
                map=metrics[MAP_KEY], metrics=metrics, epochs=epochs, iterations=iters,
                params=params,
                train_s=train_s, test_s=test_s)


def table(results: dict) -> str:
    rows = ['| detector | config | params | iterations | NDS | mAP | '
            + ' | '.join(EXTRA) + ' | train min |',
            '|---|---|---:|---:|---:|---:|' + '---:|' * len(EXTRA) + '---:|']
    for name, r in results.items():
        extra = ' | '.join(f'{r["metrics"].get(METRIC + k, float("nan")):.4f}'
                           for k in EXTRA.values())
        rows.append(f'| {name} | `{r["config"]}` | {r["params"] / 1e6:.2f} M | '
                    f'{r["iterations"]} | {r["nds"]:.4f} | {r["map"]:.4f} | {extra} | '
                    f'{r["train_s"] / 60:.1f} |')
    return '\n'.join(rows)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    import torch
    torch.set_num_threads(args.threads)
    root = Path(args.data_root).resolve()
    out = Path(args.work_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    prepare_data(root, 'default', None, args.seed)
    results = {}
    for name in args.detectors:
        work_dir = out / name
        work_dir.mkdir(parents=True, exist_ok=True)
        results[name] = run_one(name, args, root, work_dir)
        log(f'{name}: NDS {results[name]["nds"]:.4f}, mAP {results[name]["map"]:.4f}')
    summary = dict(results=results, epochs=args.epochs, seed=args.seed, data_root=str(root),
                   train_on_eval=args.train_on_eval, cfg_options=args.cfg_options,
                   torch_threads=torch.get_num_threads(), load_average=os.getloadavg(),
                   cpu_count=os.cpu_count())
    (out / 'results.json').write_text(json.dumps(summary, indent=2))
    print(table(results), flush=True)
    return summary


if __name__ == '__main__':
    main()
