"""Quickstart on CPU: synthetic nuScenes -> infos -> train GaussianLSS -> evaluate -> picture.

Usage (``bash tools/quickstart.sh`` sets up the environment and runs this)::

    python tools/quickstart.py [--data-root data/nuscenes_synthetic] [--work-dir
        work_dirs/quickstart] [--view-transform GaussianLSSTransform|LSSBaselineTransform]
        [--task vehicle|pedestrian|map|all_classes] [--epochs N] [--image-size W H]
        [--threads N] [--cfg-options key=value ...]

Steps, each printed as it runs:

1. generate the synthetic dataset (``default`` preset: 10 v1.0-mini scenes x 20 keyframes)
   into ``--data-root`` unless ``v1.0-mini/`` is already there;
2. write the info files with ``tools/dataset_converters/create_data.py`` unless they exist;
3. train ``configs/quickstart/gaussianlss_quickstart_cpu.py`` (or the LSS baseline; or the
   pedestrian, map or all-classes quickstart with ``--task``) on the mini_train scenes;
4. evaluate on the held-out mini_val scenes (``BEVIoUMetric``);
5. compare the depth distributions with the LiDAR of the same scenes
   (``tools/analysis_tools/depth_uncertainty.py``'s metrics: AbsRel, coverage of mean +- 1 sigma,
   AUSE);
6. write into ``--work-dir``: ``config.py``, ``results.json`` (metrics, the depth-uncertainty
   summary, wall times, machine load, and ``checkpoint``: the path of the last epoch's
   ``epoch_N.pth``, which mmengine's ``last_checkpoint`` file also names) and
   ``quickstart.png`` (camera images, predicted vs ground-truth BEV, GaussianLSS opacity mask,
   depth calibration).
"""
from __future__ import annotations

import os

# Before numpy and torch load: their OpenMP / OpenBLAS pools would otherwise start one thread
# per core in the main process and again in the data worker forked from it, which
# oversubscribes 2 cores (the BEVDet quickstart detector, idle: 0.71 s an iteration without
# this, 0.46 with it). torch's own pool is sized by --threads.
os.environ.setdefault('OMP_NUM_THREADS', '1')

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


REPO_ROOT = Path(__file__).resolve().parents[1]

CONFIGS = {
    'GaussianLSSTransform': REPO_ROOT / 'configs/quickstart/gaussianlss_quickstart_cpu.py',
    'LSSBaselineTransform': REPO_ROOT / 'configs/quickstart/lss_quickstart_cpu.py',
}
# --task: the GaussianLSS config of each task; the LSS baseline swaps in its view transformer
# (the vehicle configs of the two differ only there, tests/configs/test_configs.py)
TASKS = {
    'vehicle': CONFIGS['GaussianLSSTransform'],
    'pedestrian': REPO_ROOT / 'configs/quickstart/gaussianlss_pedestrian_quickstart_cpu.py',
    'map': REPO_ROOT / 'configs/quickstart/gaussianlss_map_quickstart_cpu.py',
    'all_classes': REPO_ROOT / 'configs/quickstart/gaussianlss_all_classes_quickstart_cpu.py',
}


def log(msg: str) -> None:
    print(f'[quickstart {time.strftime("%H:%M:%S")}] {msg}', flush=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--data-root', default='data/nuscenes_synthetic',
                   help='synthetic nuScenes root (generated when absent)')
    p.add_argument('--work-dir', default='work_dirs/quickstart', help='output folder')
    p.add_argument('--view-transform', default='GaussianLSSTransform', choices=sorted(CONFIGS),
                   help='GaussianLSS or the LSS baseline')
    p.add_argument('--task', default='vehicle', choices=list(TASKS),
                   help='vehicle (default), pedestrian or map segmentation, or one model for '
                        'all of them (all_classes)')
    p.add_argument('--preset', default='default', choices=['tiny', 'default'],
                   help='synthetic dataset preset when generating')
    p.add_argument('--image-size', type=int, nargs=2, default=None, metavar=('W', 'H'),
                   help='camera size of a generated dataset (default: the preset, 1600x900)')
    p.add_argument('--epochs', type=int, default=None, help='training epochs (config default)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--threads', type=int, default=1,
                   help='torch intra-op threads of the main process (default 1: with the data '
                        'worker on the other core this fills 2 cores; 2 threads on a shared '
                        '2-core machine measured ~7x slower per iteration from oversubscription)')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    return p.parse_args(argv)


def prepare_data(root: Path, preset: str, image_size, seed: int) -> dict:
    """Generate (if absent) and convert (if absent); return the step times in seconds."""
    times = {}
    if not (root / 'v1.0-mini').is_dir():
        log(f'generating the synthetic nuScenes ({preset} preset) in {root} ...')
        t = time.perf_counter()
        from projects.GaussianLSS.nuscenes_synthetic import generate_synthetic_nuscenes
        overrides = {} if image_size is None else dict(image_size=tuple(image_size))
        generate_synthetic_nuscenes(root, preset=preset, seed=seed,
                                    progress=lambda s: log(f'  {s}'), **overrides)
        times['generate_s'] = time.perf_counter() - t
    else:
        log(f'synthetic dataset found in {root}')
    infos = [root / f'nuscenes_infos_{s}.pkl' for s in ('train', 'val')]
    if not all(p.is_file() for p in infos):
        log('writing the info files (tools/dataset_converters/create_data.py) ...')
        t = time.perf_counter()
        from projects.GaussianLSS.gaussianlss_tools.tool_utils import load_tool
        create_data = load_tool(REPO_ROOT / 'tools' / 'dataset_converters' / 'create_data.py')
        create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                          '--max-sweeps', '0'])
        times['convert_s'] = time.perf_counter() - t
    else:
        log('info files found')
    return times


def config_path(view_transform: str, task: str = 'vehicle') -> Path:
    return CONFIGS[view_transform] if task == 'vehicle' else TASKS[task]


def build_cfg(args: argparse.Namespace, root: Path, work_dir: Path):
    cfg = load_cfg(config_path(args.view_transform, args.task), root, work_dir, seed=args.seed,
                   epochs=args.epochs)
    if args.task != 'vehicle' and args.view_transform != 'GaussianLSSTransform':
        from mmengine.config import Config
        cfg.model.view_transform = Config.fromfile(
            str(CONFIGS[args.view_transform])).model.view_transform
    if args.cfg_options:
        cfg.merge_from_dict(args.cfg_options)
    return cfg


def load_cfg(config: Path, root: Path, work_dir: Path, seed: int = 0, epochs: int | None = None,
             cfg_options: dict | None = None):
    """A quickstart config pointed at ``root`` and ``work_dir``, seeded; ``epochs`` (when
    given) replaces the schedule's length, the cosine period, the evaluation and checkpoint
    interval with it."""
    from mmengine.config import Config

    from projects.GaussianLSS.gaussianlss_tools import tool_utils

    cfg = Config.fromfile(str(config))
    # datasets, the evaluators' devkit tables and the map stages move to ``root``; the
    # detection json follows cfg.work_dir through the config's GaussianLSSResultsDirHook
    tool_utils.set_data_root(cfg, str(root))
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=seed)
    if epochs is not None:
        cfg.train_cfg.max_epochs = epochs
        cfg.train_cfg.val_interval = epochs
        cfg.default_hooks.checkpoint.interval = epochs
        for sched in cfg.param_scheduler:
            if sched.type == 'CosineAnnealingLR':
                sched.T_max = sched.end = epochs
    if cfg_options:
        cfg.merge_from_dict(cfg_options)
    return cfg


def test_after_training(runner) -> dict:
    """The test metrics of the model ``runner`` has just trained, in the same process.

    ``Runner.test`` runs the hooks' ``before_run`` a second time. After ``train`` that makes
    mmengine's ``EMAHook`` rebuild its average from the raw weights, so a config with EMA
    would be scored on its raw weights, not on the averaged ones its checkpoint holds (and
    ``tools/test.py`` scores). The test loop runs the hooks the evaluation needs
    (``before_test``: the results folder; ``before_test_epoch``: EMA swaps its average in).
    """
    metrics = runner.test_loop.run()
    runner.call_hook('after_run')
    return metrics


def depth_summary(runner) -> dict:
    """The depth distributions against the test split's LiDAR (AbsRel, coverage at k = 1,
    AUSE, ...: ``gaussianlss_tools/depth_uncertainty.py``'s ``summary``)."""
    from projects.GaussianLSS.gaussianlss_tools import depth_uncertainty as du

    return du.summary(du.evaluate_pairs(du.collect_lidar_pairs(runner.model,
                                                               runner.test_dataloader)))


def save_picture(runner, path: Path, calibration: dict | None = None) -> None:
    """One val sample: cameras (low-opacity regions tinted), predicted vs ground-truth vehicle
    BEV, depth uncertainty and the splatted Gaussians (the drawing of tools/misc/visualize.py), and
    the split's depth calibration curve when given."""
    import cv2

    from projects.GaussianLSS.gaussianlss_tools.figures import (predict_for_visualization,
                                                                prediction_figure)

    data = next(iter(runner.test_dataloader))
    vis = predict_for_visualization(runner.model, data)
    cv2.imwrite(str(path), prediction_figure(vis[0], draw_ellipses=True,
                                             calibration=calibration))


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    if args.threads < 1:
        raise ValueError(f'--threads must be >= 1, got {args.threads}')
    t0 = time.perf_counter()
    import torch
    torch.set_num_threads(args.threads)
    root = Path(args.data_root).resolve()
    work_dir = Path(args.work_dir).resolve()
    work_dir.mkdir(parents=True, exist_ok=True)
    times = prepare_data(root, args.preset, args.image_size, args.seed)

    from mmengine.runner import Runner

    cfg = build_cfg(args, root, work_dir)
    cfg.dump(str(work_dir / 'config.py'))
    log(f'training {args.view_transform} for {cfg.train_cfg.max_epochs} epochs '
        f'(config {config_path(args.view_transform, args.task).relative_to(REPO_ROOT)}) ...')
    t = time.perf_counter()
    runner = Runner.from_cfg(cfg)
    runner.train()
    times['train_s'] = time.perf_counter() - t
    ckpts = sorted(work_dir.glob('epoch_*.pth'), key=lambda p: p.stat().st_mtime)
    if not ckpts:
        raise FileNotFoundError(f'no checkpoint was written to {work_dir}')
    log('evaluating on the held-out scenes (mini_val) ...')
    t = time.perf_counter()
    metrics = {k: float(v) for k, v in test_after_training(runner).items()}
    times['test_s'] = time.perf_counter() - t
    log('depth uncertainty against the LiDAR of the held-out scenes ...')
    t = time.perf_counter()
    depth = depth_summary(runner)
    times['depth_uncertainty_s'] = time.perf_counter() - t
    log('drawing the picture ...')
    save_picture(runner, work_dir / 'quickstart.png', depth['calibration_curve'])
    times['total_s'] = time.perf_counter() - t0
    results = dict(view_transform=args.view_transform, task=args.task, metrics=metrics,
                   depth_uncertainty=depth, times=times, checkpoint=str(ckpts[-1]),
                   epochs=cfg.train_cfg.max_epochs,
                   batch_size=cfg.train_dataloader.batch_size,
                   lr=cfg.optim_wrapper.optimizer.lr, data_root=str(root),
                   load_average=os.getloadavg(), cpu_count=os.cpu_count(),
                   torch_threads=torch.get_num_threads())
    (work_dir / 'results.json').write_text(json.dumps(results, indent=2))
    ious = ', '.join(f'{c}/iou_max = {metrics[f"{c}/iou_max"]:.4f}'
                     for c in cfg.test_evaluator.classes if f'{c}/iou_max' in metrics)
    log(f'{ious}; depth vs LiDAR: AbsRel '
        f'{depth["abs_rel"]:.3f}, coverage at 1 sigma {100 * depth["coverage_k1"]:.1f} % '
        f'(Gaussian 68.3 %), AUSE {depth["ause"]:.3f}; total '
        f'{times["total_s"] / 60:.1f} min; outputs in {work_dir} (checkpoint '
        f'{ckpts[-1].name})')
    return results


if __name__ == '__main__':
    main()
