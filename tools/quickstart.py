"""Quickstart on CPU: synthetic nuScenes -> infos -> train GaussianLSS -> evaluate -> picture.

Usage (``bash tools/quickstart.sh`` sets up the environment and runs this)::

    python tools/quickstart.py [--data-root data/nuscenes_synthetic] [--work-dir
        work_dirs/quickstart] [--view-transform GaussianLSSTransform|LSSBaselineTransform]
        [--epochs N] [--image-size W H] [--threads N] [--cfg-options key=value ...]

Steps, each printed as it runs:

1. generate the synthetic dataset (``default`` preset: 10 v1.0-mini scenes x 20 keyframes)
   into ``--data-root`` unless ``v1.0-mini/`` is already there;
2. write the info files with ``tools/create_data.py`` unless they exist;
3. train ``configs/quickstart/gaussianlss_quickstart_cpu.py`` (or the LSS baseline) on the
   mini_train scenes;
4. evaluate on the held-out mini_val scenes (``BEVIoUMetric``);
5. write into ``--work-dir``: ``config.py``, ``checkpoint.pth``, ``results.json`` (metrics,
   wall times, machine load) and ``quickstart.png`` (camera images, predicted vs ground-truth
   BEV, GaussianLSS opacity mask).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

CONFIGS = {
    'GaussianLSSTransform': REPO_ROOT / 'configs/quickstart/gaussianlss_quickstart_cpu.py',
    'LSSBaselineTransform': REPO_ROOT / 'configs/quickstart/lss_quickstart_cpu.py',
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
        from projects.GaussianLSS.gaussianlss.datasets.synthetic import \
            generate_synthetic_nuscenes
        overrides = {} if image_size is None else dict(image_size=tuple(image_size))
        generate_synthetic_nuscenes(root, preset=preset, seed=seed,
                                    progress=lambda s: log(f'  {s}'), **overrides)
        times['generate_s'] = time.perf_counter() - t
    else:
        log(f'synthetic dataset found in {root}')
    infos = [root / f'nuscenes_infos_{s}.pkl' for s in ('train', 'val')]
    if not all(p.is_file() for p in infos):
        log('writing the info files (tools/create_data.py) ...')
        t = time.perf_counter()
        sys.path.insert(0, str(REPO_ROOT / 'tools'))
        try:
            import create_data
        finally:
            sys.path.pop(0)
        create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                          '--max-sweeps', '0'])
        times['convert_s'] = time.perf_counter() - t
    else:
        log('info files found')
    return times


def build_cfg(args: argparse.Namespace, root: Path, work_dir: Path):
    from mmengine.config import Config

    cfg = Config.fromfile(str(CONFIGS[args.view_transform]))
    data_root = str(root).rstrip('/') + '/'
    cfg.data_root = data_root
    for split in ('train_dataloader', 'val_dataloader', 'test_dataloader'):
        cfg[split].dataset.data_root = data_root
    cfg.work_dir = str(work_dir)
    cfg.randomness = dict(seed=args.seed)
    if args.epochs is not None:
        cfg.train_cfg.max_epochs = args.epochs
        cfg.train_cfg.val_interval = args.epochs
        cfg.default_hooks.checkpoint.interval = args.epochs
        for sched in cfg.param_scheduler:
            if sched.type == 'CosineAnnealingLR':
                sched.T_max = sched.end = args.epochs
    if args.cfg_options:
        cfg.merge_from_dict(args.cfg_options)
    return cfg


def _colorize(prob, gt=None):
    """(H, W) probability (+ optional gt) -> (H, W, 3) uint8 BGR, y up (front at the top)."""
    import numpy as np

    img = (np.clip(prob, 0, 1) * 255).astype(np.uint8)
    out = np.stack([img] * 3, -1)
    if gt is not None:
        edge = (gt > 0.5).astype(np.uint8)
        import cv2
        contour = cv2.morphologyEx(edge, cv2.MORPH_GRADIENT, np.ones((2, 2), np.uint8)) > 0
        out[contour] = (0, 0, 255)
    return out[::-1].copy()  # rows are +y (forward): flip so forward is up


def save_picture(runner, path: Path) -> None:
    """Camera images, predicted vs ground-truth vehicle BEV and opacity of one val sample."""
    import cv2
    import numpy as np
    import torch

    model = runner.model
    model.eval()
    loader = runner.test_dataloader
    data = next(iter(loader))
    with torch.no_grad():
        data = model.data_preprocessor(data, False)
        out = model.predict(data['inputs'], data['data_samples'])
    s = out[0]
    imgs = data['inputs']['imgs'][0]  # (N, 3, H, W) normalised RGB
    mean = torch.tensor([123.675, 116.28, 103.53]).view(3, 1, 1)
    std = torch.tensor([58.395, 57.12, 57.375]).view(3, 1, 1)
    cams = [(im * std + mean).clamp(0, 255).byte().permute(1, 2, 0).numpy()[..., ::-1]
            for im in imgs]
    h, w = cams[0].shape[:2]
    top = np.concatenate(cams[:3], 1)
    bottom = np.concatenate(cams[3:6], 1) if len(cams) >= 6 else np.zeros_like(top)
    cam_panel = np.concatenate([top, bottom], 0)
    groups = list(s.metainfo['bev_target_groups'])
    pred = s.pred_bev.seg[0].cpu().numpy()
    gt = s.gt_bev.seg[groups.index(s.pred_bev.groups[0])].cpu().numpy()
    size = cam_panel.shape[0]
    panels = [cv2.resize(_colorize(pred, gt), (size, size), interpolation=cv2.INTER_NEAREST),
              cv2.resize(_colorize(gt), (size, size), interpolation=cv2.INTER_NEAREST)]
    titles = ['cameras (FL F FR / BL B BR)', 'pred (red: gt)', 'gt vehicle']
    aux = getattr(model.view_transform, 'last_aux', None) or {}
    rows = [np.concatenate([cam_panel] + panels, 1)]
    if 'opacity' in aux:
        op = aux['opacity'][0].cpu().numpy()  # (N, fH, fW)
        tiles = [cv2.resize((np.clip(o, 0, 1) * 255).astype(np.uint8), (w, h),
                            interpolation=cv2.INTER_NEAREST) for o in op]
        op_panel = np.concatenate([np.concatenate(tiles[:3], 1),
                                   np.concatenate(tiles[3:6], 1)], 0)
        op_panel = cv2.applyColorMap(op_panel, cv2.COLORMAP_VIRIDIS)
        pad = np.zeros((op_panel.shape[0], rows[0].shape[1] - op_panel.shape[1], 3), np.uint8)
        rows.append(np.concatenate([op_panel, pad], 1))
        titles.append('GaussianLSS opacity per feature pixel (bright = kept)')
    canvas = np.concatenate(rows, 0)
    y = 16
    for i, t in enumerate(titles[:3]):
        x = [0, cam_panel.shape[1], cam_panel.shape[1] + size][i] + 4
        cv2.putText(canvas, t, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 255, 255), 1)
    if len(titles) > 3:
        cv2.putText(canvas, titles[3], (4, rows[0].shape[0] + 16), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (0, 255, 255), 1)
    cv2.imwrite(str(path), canvas)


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
        f'(config {CONFIGS[args.view_transform].relative_to(REPO_ROOT)}) ...')
    t = time.perf_counter()
    runner = Runner.from_cfg(cfg)
    runner.train()
    times['train_s'] = time.perf_counter() - t
    ckpts = sorted(work_dir.glob('epoch_*.pth'), key=lambda p: p.stat().st_mtime)
    if not ckpts:
        raise FileNotFoundError(f'no checkpoint was written to {work_dir}')
    shutil.copyfile(ckpts[-1], work_dir / 'checkpoint.pth')
    log('evaluating on the held-out scenes (mini_val) ...')
    t = time.perf_counter()
    metrics = {k: float(v) for k, v in runner.test().items()}
    times['test_s'] = time.perf_counter() - t
    log('drawing the picture ...')
    save_picture(runner, work_dir / 'quickstart.png')
    times['total_s'] = time.perf_counter() - t0
    results = dict(view_transform=args.view_transform, metrics=metrics, times=times,
                   epochs=cfg.train_cfg.max_epochs,
                   batch_size=cfg.train_dataloader.batch_size,
                   lr=cfg.optim_wrapper.optimizer.lr, data_root=str(root),
                   load_average=os.getloadavg(), cpu_count=os.cpu_count(),
                   torch_threads=torch.get_num_threads())
    (work_dir / 'results.json').write_text(json.dumps(results, indent=2))
    key = 'vehicle/iou_max'
    log(f'{key} = {metrics.get(key, float("nan")):.4f}, vehicle/iou@0.50 = '
        f'{metrics.get("vehicle/iou@0.50", float("nan")):.4f}; total '
        f'{times["total_s"] / 60:.1f} min; outputs in {work_dir}')
    return results


if __name__ == '__main__':
    main()
