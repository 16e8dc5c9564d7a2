"""Benchmark of ``gaussianlss_ops.rasterize_bev_gaussians`` on GaussianLSS-shaped input.

Input: 6 cameras x 28 x 60 feature pixels = 10,080 Gaussians with C = 128 features. Each
feature pixel's ray through a nuScenes camera rig (the real intrinsics/extrinsics of
``../shared/data/nuscenes_sample/*.pkl`` when present, else built-in nuScenes-like values) is
sampled at 64 depth-bin centres in [1, 61] m; with a depth distribution p over the bins the
Gaussian has mean mu = sum_i p_i X_i and covariance (k^2 / 9) sum_i p_i (X_i - mu)(X_i - mu)^T
(k = 0.5), projected to the BEV plane (0.5 m/px over +-50 m at 200 x 200; 1 m and 2 m at
100 and 50) plus 0.3 px^2 on the diagonal. Two depth cases: "wide" (near-uniform p, an
untrained network) and "sharp" (a peaked p, a trained one).

Measured in the same run: our op (forward, backward), the PyTorch reference, and LSS-style
sum-pooling of the same features lifted at the 64 depth bins (645,120 points, index_add_),
plus the memory bandwidth of a large tensor copy and the bytes the op must move, giving the
bandwidth floor and our time / floor, and the (pixel, Gaussian) pairs that pass the 1/255
cut (dense count: the compositing work no kernel can skip at that grid).

Usage (from the repo root):
    PYTHONPATH=. python tools/analysis_tools/benchmark_rasterize.py [--device cuda]
        [--out results.md | results.json] [--repeats 20] [--no-reference] [--threads 1]
        [--timer thread]   # with --threads 1: min CPU time of the thread, not wall time
"""
from __future__ import annotations

import argparse
import json
import math
import pickle
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from gaussianlss_ops import rasterize_bev_gaussians, rasterize_bev_gaussians_reference

REPO = Path(__file__).resolve().parents[2]
SAMPLE_DIR = REPO.parent / 'shared' / 'data' / 'nuscenes_sample'
CAMERAS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
           'CAM_BACK_RIGHT')
FEAT_H, FEAT_W, STRIDE = 28, 60, 16       # 448 x 960 network input
RESIZE, CROP_TOP = 0.6, 540 - 448         # 1600 x 900 -> 960 x 540, keep the bottom 448 rows
DEPTH_BINS = 64
DEPTH_MIN, DEPTH_MAX = 1.0, 61.0
K_SIGMA = 0.5
DILATION = 0.3                            # px^2 added to the BEV covariance diagonal
BEV_RANGE = 50.0                          # metres, grid covers [-50, 50)^2
GRIDS = (50, 100, 200)


def load_rig() -> tuple[torch.Tensor, torch.Tensor, str]:
    """(6, 3, 3) intrinsics of the 1600x900 images, (6, 4, 4) lidar2cam, and the source."""
    pkls = sorted(SAMPLE_DIR.glob('*.pkl')) if SAMPLE_DIR.is_dir() else []
    if pkls:
        with open(pkls[0], 'rb') as f:
            info = pickle.load(f)['data_list'][0]['images']
        k = torch.tensor([info[c]['cam2img'] for c in CAMERAS], dtype=torch.float64)
        l2c = torch.tensor([info[c]['lidar2cam'] for c in CAMERAS], dtype=torch.float64)
        return k[:, :3, :3], l2c, f'nuScenes sample {pkls[0].name}'
    # Built-in rig: LiDAR frame x right, y forward, z up; yaw counter-clockwise from +y.
    yaws = (0.0, -55.0, 55.0, 180.0, 110.0, -110.0)
    focals = (1266.0, 1260.0, 1260.0, 800.0, 1260.0, 1260.0)
    ks, l2cs = [], []
    for yaw, fc in zip(yaws, focals):
        y = math.radians(yaw)
        fwd = torch.tensor([-math.sin(y), math.cos(y), 0.0], dtype=torch.float64)
        right = torch.tensor([math.cos(y), math.sin(y), 0.0], dtype=torch.float64)
        down = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)
        c2l = torch.eye(4, dtype=torch.float64)
        c2l[:3, :3] = torch.stack([right, down, fwd], dim=1)
        c2l[:3, 3] = 0.8 * fwd + torch.tensor([0.0, 0.0, -0.3], dtype=torch.float64)
        l2cs.append(torch.linalg.inv(c2l))
        ks.append(torch.tensor([[fc, 0, 800.0], [0, fc, 450.0], [0, 0, 1]], dtype=torch.float64))
    return torch.stack(ks), torch.stack(l2cs), 'built-in nuScenes-like rig'


def depth_distribution(case: str, n: int, gen: torch.Generator) -> torch.Tensor:
    """(n, DEPTH_BINS) depth probabilities."""
    if case == 'wide':
        logits = 0.3 * torch.randn(n, DEPTH_BINS, generator=gen, dtype=torch.float64)
    else:
        centre = torch.rand(n, 1, generator=gen, dtype=torch.float64) * (DEPTH_BINS - 1)
        width = 0.7 + 1.5 * torch.rand(n, 1, generator=gen, dtype=torch.float64)
        k = torch.arange(DEPTH_BINS, dtype=torch.float64)[None]
        logits = -0.5 * ((k - centre) / width) ** 2
    return torch.softmax(logits, dim=1)


def lift_points(intr: torch.Tensor, l2c: torch.Tensor) -> torch.Tensor:
    """(6 * 28 * 60, DEPTH_BINS, 3) LiDAR-frame points of every feature pixel and depth bin."""
    i, j = torch.meshgrid(torch.arange(FEAT_H, dtype=torch.float64),
                          torch.arange(FEAT_W, dtype=torch.float64), indexing='ij')
    # Feature pixel centre in the network input, then undo crop and resize.
    u = ((j + 0.5) * STRIDE) / RESIZE
    v = ((i + 0.5) * STRIDE + CROP_TOP) / RESIZE
    uv1 = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)
    step = (DEPTH_MAX - DEPTH_MIN) / DEPTH_BINS
    depths = DEPTH_MIN + (torch.arange(DEPTH_BINS, dtype=torch.float64) + 0.5) * step
    pts = []
    for cam in range(intr.shape[0]):
        rays = uv1 @ torch.linalg.inv(intr[cam]).T                     # z = 1 in camera
        xc = rays[:, None, :] * depths[None, :, None]                   # (P, D, 3)
        c2l = torch.linalg.inv(l2c[cam])
        pts.append(xc @ c2l[:3, :3].T + c2l[:3, 3])
    return torch.cat(pts, dim=0)


def make_inputs(case: str, channels: int, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    intr, l2c, source = load_rig()
    pts = lift_points(intr, l2c)                                       # (N, D, 3) metres
    n = pts.shape[0]
    p = depth_distribution(case, n, gen)
    mu = (p[..., None] * pts).sum(1)
    d = pts - mu[:, None]
    cov = (K_SIGMA ** 2 / 9.0) * torch.einsum('nd,ndi,ndj->nij', p, d, d)
    feats = torch.randn(n, channels, generator=gen)
    opac = 0.05 + 0.95 * torch.rand(n, generator=gen, dtype=torch.float64)
    return dict(points=pts, p=p, mu=mu[:, :2], cov=cov[:, :2, :2], features=feats,
                opacities=opac, source=source)


def bev_gaussians(inp: dict, grid: int, device: torch.device):
    res = 2 * BEV_RANGE / grid
    means = (inp['mu'] + BEV_RANGE) / res
    cov = inp['cov'] / res ** 2
    covs = torch.stack([cov[:, 0, 0] + DILATION, cov[:, 0, 1], cov[:, 1, 1] + DILATION], 1)
    n = means.shape[0]
    return (means.float().to(device), covs.float().to(device), inp['features'].to(device),
            inp['opacities'].float().to(device), torch.zeros(n, dtype=torch.int64,
                                                             device=device))


def lss_pool_inputs(inp: dict, grid: int, device: torch.device):
    res = 2 * BEV_RANGE / grid
    xy = inp['points'][..., :2].reshape(-1, 2)
    col = torch.floor((xy[:, 0] + BEV_RANGE) / res).long()
    row = torch.floor((xy[:, 1] + BEV_RANGE) / res).long()
    inside = (col >= 0) & (col < grid) & (row >= 0) & (row < grid)
    flat = torch.where(inside, row * grid + col, torch.full_like(col, grid * grid))
    return inp['p'].float().to(device), flat.to(device)


def lss_pool(depth: torch.Tensor, flat: torch.Tensor, feats: torch.Tensor, grid: int):
    """LSS lift (depth x context outer product) and sum-pool into the grid (one sample)."""
    lifted = (depth[:, :, None] * feats[:, None, :]).reshape(-1, feats.shape[1])
    out = feats.new_zeros(grid * grid + 1, feats.shape[1])        # last row: outside
    out = out.index_add(0, flat, lifted)
    return out[:-1].T.reshape(feats.shape[1], grid, grid)[None]


TIMER = 'wall'  # set by main(): 'wall' (median wall time) or 'thread' (min thread CPU time)


def timed(fn, device: torch.device, repeats: int, warmup: int) -> float:
    """Time of fn() in ms: the median wall time (synchronised on CUDA), or with
    ``--timer thread`` the minimum CPU time of the calling thread (CPU, one intra-op thread:
    insensitive to other processes on a shared machine, which wall time is not)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if device.type == 'cuda':
            torch.cuda.synchronize(device)
        t0 = time.thread_time() if TIMER == 'thread' else time.perf_counter()
        fn()
        if device.type == 'cuda':
            torch.cuda.synchronize(device)
        t1 = time.thread_time() if TIMER == 'thread' else time.perf_counter()
        times.append((t1 - t0) * 1e3)
    return min(times) if TIMER == 'thread' else statistics.median(times)


def bandwidth_gbs(device: torch.device) -> float:
    """Copy bandwidth (read + write bytes per second) of a 256 MiB tensor copy, GB/s."""
    src = torch.ones(64 * 1024 * 1024, dtype=torch.float32, device=device)
    dst = torch.empty_like(src)
    ms = timed(lambda: dst.copy_(src), device, repeats=10, warmup=3)
    return 2 * src.numel() * 4 / (ms * 1e-3) / 1e9


def op_bytes(n: int, c: int, grid: int, backward: bool) -> int:
    """Bytes the op must move at least (inputs read once, outputs written once)."""
    elt = 4
    inputs = n * (2 + 3 + c + 1) * elt + n * 8
    image = c * grid * grid * elt
    state = grid * grid * (elt + 4)                                # final_T + n_contrib
    if not backward:
        return inputs + image + state
    return image + inputs + state + n * (2 + 3 + c + 1) * elt    # grad_out in, grads out


def count_pairs(means: torch.Tensor, covs: torch.Tensor, opac: torch.Tensor, grid: int,
                tile: int = 16) -> int:
    """(pixel, Gaussian) pairs inside the footprint with alpha >= 1/255, by dense evaluation
    per tile (before the T < 1e-4 stop): the work the op cannot avoid at this grid."""
    sxx, sxy, syy = covs.unbind(1)
    det = sxx * syy - sxy * sxy
    a, b, cc = syy / det, -sxy / det, sxx / det
    lam = 0.5 * (sxx + syy) + torch.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy)
    rad = torch.ceil(3.0 * torch.sqrt(lam))
    centres = torch.arange(grid, dtype=means.dtype, device=means.device) + 0.5
    total = 0
    for y0 in range(0, grid, tile):
        py = centres[y0:y0 + tile]
        for x0 in range(0, grid, tile):
            px = centres[x0:x0 + tile]
            near = ((means[:, 0] + rad >= px[0]) & (means[:, 0] - rad <= px[-1]) &
                    (means[:, 1] + rad >= py[0]) & (means[:, 1] - rad <= py[-1]))
            i = near.nonzero().squeeze(1)
            if i.numel() == 0:
                continue
            x, y = torch.meshgrid(px, py, indexing='xy')
            dx = x.reshape(-1, 1) - means[i, 0]
            dy = y.reshape(-1, 1) - means[i, 1]
            inside = (dx.abs() <= rad[i]) & (dy.abs() <= rad[i])
            power = -0.5 * (a[i] * dx * dx + 2 * b[i] * dx * dy + cc[i] * dy * dy)
            alpha = torch.clamp(opac[i] * torch.exp(power), max=0.99)
            total += int(((alpha >= 1 / 255) & inside).sum())
    return total


def run_case(case: str, inp: dict, grids, device, repeats, with_ref, with_lss, bw) -> list:
    rows = []
    n, c = inp['features'].shape
    for grid in grids:
        args = bev_gaussians(inp, grid, device)
        leaves = [a.clone().requires_grad_(True) for a in args[:4]]
        call = lambda: rasterize_bev_gaussians(*leaves, args[4], 1, grid, grid)  # noqa: E731
        with torch.no_grad():
            fwd = timed(call, device, repeats, warmup=2)
        out = call()
        g = torch.randn_like(out)
        bwd = timed(lambda: torch.autograd.grad(out, leaves, g, retain_graph=True), device,
                    repeats, warmup=2)
        row = dict(case=case, grid=f'{grid}x{grid}', fwd_ms=fwd, bwd_ms=bwd)
        nz = (out.detach().abs().sum(1) > 0).float().mean().item()
        row['covered'] = nz
        with torch.no_grad():
            row['pairs'] = count_pairs(args[0], args[1], args[3], grid)
        if with_ref:
            rcall = lambda: rasterize_bev_gaussians_reference(  # noqa: E731
                *leaves, args[4], 1, grid, grid)
            with torch.no_grad():
                row['ref_fwd_ms'] = timed(rcall, device, max(1, repeats // 10), warmup=1)
            rout = rcall()
            row['ref_bwd_ms'] = timed(
                lambda: torch.autograd.grad(rout, leaves, g, retain_graph=True), device,
                max(1, repeats // 10), warmup=1)
            row['ref_max_abs_diff'] = (rout - out).abs().max().item()
            del rout
        if with_lss:
            depth, flat = lss_pool_inputs(inp, grid, device)
            feats = leaves[2]
            with torch.no_grad():
                row['lss_fwd_ms'] = timed(lambda: lss_pool(depth, flat, feats, grid), device,
                                          max(3, repeats // 4), warmup=1)
            lout = lss_pool(depth, flat, feats, grid)
            row['lss_bwd_ms'] = timed(
                lambda: torch.autograd.grad(lout, feats, g, retain_graph=True), device,
                max(3, repeats // 4), warmup=1)
            del lout
        fb, bb = op_bytes(n, c, grid, False), op_bytes(n, c, grid, True)
        row['fwd_MB'] = fb / 1e6
        row['bwd_MB'] = bb / 1e6
        row['fwd_floor_ms'] = fb / (bw * 1e9) * 1e3
        row['bwd_floor_ms'] = bb / (bw * 1e9) * 1e3
        rows.append(row)
    if len(grids) > 1:
        tot = dict(case=case, grid='+'.join(str(g) for g in grids))
        for key in rows[0]:
            if key.endswith('_ms') or key.endswith('_MB') or key == 'pairs':
                tot[key] = sum(r[key] for r in rows if key in r)
        rows.append(tot)
    return rows


COLUMNS = [('case', 'case', '{}'), ('grid', 'grid', '{}'),
           ('fwd_ms', 'fwd ms', '{:.2f}'), ('bwd_ms', 'bwd ms', '{:.2f}'),
           ('fwd_floor_ms', 'fwd floor ms', '{:.2f}'), ('bwd_floor_ms', 'bwd floor ms', '{:.2f}'),
           ('fwd_x_floor', 'fwd / floor', '{:.1f}x'), ('bwd_x_floor', 'bwd / floor', '{:.1f}x'),
           ('ref_fwd_ms', 'ref fwd ms', '{:.0f}'), ('ref_bwd_ms', 'ref bwd ms', '{:.0f}'),
           ('lss_fwd_ms', 'LSS pool fwd ms', '{:.1f}'), ('lss_bwd_ms', 'LSS pool bwd ms', '{:.1f}'),
           ('fwd_MB', 'fwd MB', '{:.1f}'), ('bwd_MB', 'bwd MB', '{:.1f}'),
           ('covered', 'px covered', '{:.0%}'), ('pairs', 'pairs', '{:,}'),
           ('ref_max_abs_diff', 'max |op-ref|', '{:.1e}')]


def to_markdown(rows: list) -> str:
    cols = [c for c in COLUMNS if any(c[0] in r for r in rows)]
    lines = ['| ' + ' | '.join(c[1] for c in cols) + ' |',
             '|' + '|'.join('---' for _ in cols) + '|']
    for r in rows:
        lines.append('| ' + ' | '.join(c[2].format(r[c[0]]) if c[0] in r else '' for c in cols)
                     + ' |')
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--device', default='cpu')
    ap.add_argument('--channels', type=int, default=128)
    ap.add_argument('--repeats', type=int, default=20)
    ap.add_argument('--cases', default='wide,sharp')
    ap.add_argument('--grids', default='50,100,200')
    ap.add_argument('--no-reference', action='store_true', help='skip the PyTorch reference')
    ap.add_argument('--no-lss', action='store_true', help='skip the LSS pooling baseline')
    ap.add_argument('--out', help='write the table as .md or .json')
    ap.add_argument('--threads', type=int, default=0,
                    help='intra-op threads (torch.set_num_threads); 0 keeps the default')
    ap.add_argument('--timer', choices=('wall', 'thread'), default='wall',
                    help='wall: median wall time; thread: min CPU time of this thread (CPU '
                         'only, needs --threads 1; robust on a shared machine)')
    args = ap.parse_args(argv)
    global TIMER
    TIMER = args.timer
    if args.timer == 'thread' and (args.device != 'cpu' or args.threads != 1):
        ap.error('--timer thread needs --device cpu and --threads 1 (it counts the CPU time '
                 'of the calling thread only)')
    device = torch.device(args.device)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    if device.type == 'cuda' and not torch.cuda.is_available():
        ap.error('--device cuda given but torch.cuda.is_available() is False')
    grids = tuple(int(g) for g in args.grids.split(','))
    bw = bandwidth_gbs(device)
    machine = (torch.cuda.get_device_name(device) if device.type == 'cuda' else
               f'{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads')
    rows, source = [], ''
    for case in args.cases.split(','):
        inp = make_inputs(case, args.channels)
        source = inp['source']
        rows += run_case(case, inp, grids, device, args.repeats, not args.no_reference,
                         not args.no_lss, bw)
    for r in rows:
        r['fwd_x_floor'] = r['fwd_ms'] / r['fwd_floor_ms']
        r['bwd_x_floor'] = r['bwd_ms'] / r['bwd_floor_ms']
    stat = 'min thread CPU time' if args.timer == 'thread' else 'median wall time'
    if device.type == 'cpu':  # the ISA variant of the CPU kernels (GAUSSIAN_LSS_CPU_ISA)
        machine += f', kernels {torch.ops.gaussian_lss._cpu_kernel_isa()}'
    header = (f'device: {device} ({machine}); torch {torch.__version__}; copy bandwidth '
              f'{bw:.1f} GB/s; N = {6 * FEAT_H * FEAT_W}, C = {args.channels}, B = 1; rig: '
              f'{source}; {stat} of {args.repeats} (reference: {max(1, args.repeats // 10)})')
    table = to_markdown(rows)
    print(header)
    print(table)
    if args.out:
        out = Path(args.out)
        if out.suffix == '.json':
            out.write_text(json.dumps(dict(header=header, bandwidth_gbs=bw, rows=rows), indent=1))
        else:
            out.write_text(header + '\n\n' + table + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
