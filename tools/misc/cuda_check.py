"""GPU-side checks of the CUDA Gaussian BEV splatting kernels (run by tools/cuda_check.sh).

Independent of the test suite: it calls the dispatcher ops directly, so it needs only torch and
the built ``ops/_C*.so`` (no mmcv / mmdet3d, no ``gaussianlss_ops`` Python wrapper).

Sub-commands (each prints a plain-text table to stdout):
    env      torch / CUDA / GPU description.
    compare  CUDA against the CPU kernel on random problems: forward (out, final_T) and, with
             one shared random cotangent, the four input gradients; a float64 gradcheck on
             CUDA; forward determinism; the empty-input and bad-batch-id paths.
    time     forward and backward wall time on CUDA for a few BEV-sized problems.

Usage: python tools/misc/cuda_check.py {env,compare,time} [--device cuda]
"""
from __future__ import annotations

import argparse
import glob
import importlib.machinery
import math
import os.path as osp
import sys
import time
from typing import Callable

import torch

ROOT = osp.dirname(osp.dirname(osp.dirname(osp.abspath(__file__))))
OPS = ('rasterize_bev_gaussians_forward', 'rasterize_bev_gaussians_backward')


def load_ops() -> None:
    """Loads ops/_C*.so (TORCH_LIBRARY registrations) unless the ops are registered already."""
    names = torch._C._dispatch_get_all_op_names()
    if all(f'gaussian_lss::{op}' in names for op in OPS):
        return
    found = [p for s in importlib.machinery.EXTENSION_SUFFIXES
             for p in glob.glob(osp.join(ROOT, 'ops', '_C' + s))]
    if not found:
        raise SystemExit('no ops/_C*.so: build first with '
                         '`FORCE_CUDA=1 python setup.py build_ext --inplace`')
    torch.ops.load_library(found[0])


def forward(means, covs, feats, opac, bids, b, h, w, blend):
    """(out, final_T, n_contrib); the op's tile lists (tile_offsets, flatten_ids) are not
    used here: without them the backward bins again (the same lists, so the same result)."""
    return torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
        means, covs, feats, opac, bids, b, h, w, blend)[:3]


def backward(gout, means, covs, feats, opac, bids, final_t, n_contrib, b, h, w, blend):
    return torch.ops.gaussian_lss.rasterize_bev_gaussians_backward(
        gout, means, covs, feats, opac, bids, final_t, n_contrib, b, h, w, blend)


def make_problem(n: int, c: int, b: int, h: int, w: int, dtype: torch.dtype, seed: int,
                 invalid: bool = True) -> tuple[torch.Tensor, ...]:
    """Random Gaussians on the CPU: means (N, 2) px, covs (N, 3) px^2, feats (N, C),
    opacities (N,), batch_ids (N,). Some opacities tie on purpose (the stable order matters)
    and, with ``invalid``, a few Gaussians are degenerate or non-finite."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([w, h]) * 1.2 - \
        torch.tensor([w, h]) * 0.1
    # Covariance from a random rotation and scales of 0.3 to 6 px.
    theta = torch.rand(n, generator=g, dtype=torch.float64) * math.pi
    s = 0.3 + torch.rand(n, 2, generator=g, dtype=torch.float64) * 5.7
    ct, st = torch.cos(theta), torch.sin(theta)
    sxx = ct ** 2 * s[:, 0] ** 2 + st ** 2 * s[:, 1] ** 2
    syy = st ** 2 * s[:, 0] ** 2 + ct ** 2 * s[:, 1] ** 2
    sxy = ct * st * (s[:, 0] ** 2 - s[:, 1] ** 2)
    covs = torch.stack([sxx, sxy, syy], 1)
    feats = torch.randn(n, c, generator=g, dtype=torch.float64)
    opac = torch.rand(n, generator=g, dtype=torch.float64)
    opac[::7] = 0.5  # ties
    opac[1::11] = 1.0  # clamped at 0.99 near the mean
    bids = torch.randint(0, b, (n,), generator=g)
    if invalid and n >= 40:
        covs[3] = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)  # det = 0
        covs[5, 0] = -1.0
        means[8, 0] = float('nan')
        opac[13] = float('inf')
    return tuple(t.to(dtype) if t.is_floating_point() else t
                 for t in (means, covs, feats, opac, bids))


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max(1, max |b|): relative to the tensor's scale."""
    if a.numel() == 0:
        return 0.0
    a, b = a.double().cpu(), b.double().cpu()
    return float((a - b).abs().max() / b.abs().max().clamp(min=1.0))


def cmd_env() -> int:
    print(f'python {sys.version.split()[0]}, torch {torch.__version__}, '
          f'torch CUDA {torch.version.cuda}')
    if not torch.cuda.is_available():
        print('no CUDA device visible')
        return 1
    p = torch.cuda.get_device_properties(0)
    print(f'device: {p.name}, sm_{p.major}{p.minor}, {p.multi_processor_count} SMs, '
          f'{p.total_memory / 2**30:.1f} GiB')
    return 0


def cmd_compare(device: str = 'cuda') -> int:
    load_ops()
    dev = torch.device(device)
    failures = []
    print(f'{"case":52s} {"out":>9s} {"final_T":>9s} {"g_means":>9s} {"g_covs":>9s} '
          f'{"g_feats":>9s} {"g_opac":>9s}  verdict')
    cases = [
        # n, c, b, h, w, dtype, blend
        (300, 1, 1, 37, 45, torch.float32, 'alpha'),
        (300, 3, 2, 40, 33, torch.float32, 'sum'),
        (500, 16, 2, 64, 64, torch.float32, 'alpha'),
        (800, 40, 1, 50, 70, torch.float32, 'alpha'),
        (2000, 128, 2, 100, 100, torch.float32, 'alpha'),
        (2000, 128, 2, 100, 100, torch.float32, 'sum'),
        (400, 5, 2, 48, 40, torch.float64, 'alpha'),
        (400, 20, 1, 48, 40, torch.float64, 'sum'),
        (4000, 64, 1, 128, 128, torch.float64, 'alpha'),
        (60, 8, 3, 17, 19, torch.float32, 'alpha'),  # some samples empty / tiny images
    ]
    for k, (n, c, b, h, w, dt, blend) in enumerate(cases):
        cpu = make_problem(n, c, b, h, w, dt, seed=k)
        gpu = tuple(t.to(dev) for t in cpu)
        out_c, ft_c, nc_c = forward(*cpu, b, h, w, blend)
        out_g, ft_g, nc_g = forward(*gpu, b, h, w, blend)
        gout = torch.randn(out_c.shape, generator=torch.Generator().manual_seed(100 + k),
                           dtype=torch.float64).to(dt)
        gr_c = backward(gout, *cpu, ft_c, nc_c, b, h, w, blend)
        gr_g = backward(gout.to(dev), *gpu, ft_g, nc_g, b, h, w, blend)
        errs = [rel_err(out_g, out_c), rel_err(ft_g, ft_c)] + \
            [rel_err(x, y) for x, y in zip(gr_g, gr_c)]
        # Forward within 1e-5 of the CPU (both dtypes); gradients sum many atomics in float32.
        tol_fwd = 1e-5
        tol_bwd = 1e-4 if dt == torch.float32 else 1e-9
        ok = max(errs[:2]) <= tol_fwd and max(errs[2:]) <= tol_bwd
        # The forward must be bitwise reproducible (no atomics in it).
        again = forward(*gpu, b, h, w, blend)
        ok_det = torch.equal(again[0], out_g) and torch.equal(again[1], ft_g) and \
            torch.equal(again[2], nc_g)
        name = f'N={n} C={c} B={b} {h}x{w} {str(dt)[6:]} {blend}'
        verdict = ('ok' if ok else 'MISMATCH') + ('' if ok_det else ' NONDETERMINISTIC-FWD')
        print(f'{name:52s} ' + ' '.join(f'{e:9.2e}' for e in errs) + f'  {verdict}')
        if not (ok and ok_det):
            failures.append(name)

    # float64 gradcheck of the op on the device (through the Autograd registration).
    for blend in ('alpha', 'sum'):
        m, cv, f, o, bi = (t.to(dev) for t in make_problem(12, 3, 2, 12, 13, torch.float64,
                                                           seed=7, invalid=False))
        # Keep opacities away from the 0.99 clamp and the 1/255 cut edges at pixel centres.
        o = 0.2 + 0.6 * o
        args = [t.clone().requires_grad_(True) for t in (m, cv, f, o)]

        def fn(mm, cc, ff, oo, _blend=blend):
            return forward(mm, cc, ff, oo, bi, 2, 12, 13, _blend)[0]

        try:
            passed = torch.autograd.gradcheck(fn, args, eps=1e-6, atol=1e-5, rtol=1e-4,
                                              nondet_tol=1e-10)
        except Exception as exc:  # report, keep going
            passed = False
            print(f'gradcheck {blend}: {type(exc).__name__}: {str(exc)[:400]}')
        print(f'gradcheck float64 {device} {blend:5s}: {"ok" if passed else "FAILED"}')
        if not passed:
            failures.append(f'gradcheck {blend}')

    # Empty input and a sample without Gaussians: zeros, final_T = 1, n_contrib = 0.
    e = make_problem(0, 4, 2, 9, 10, torch.float32, seed=0)
    out, ft, nc = forward(*(t.to(dev) for t in e), 2, 9, 10, 'alpha')
    ok_empty = bool((out == 0).all() and (ft == 1).all() and (nc == 0).all())
    print(f'N=0 forward: {"ok" if ok_empty else "FAILED"}')
    if not ok_empty:
        failures.append('N=0')

    # A bad batch id must raise and name batch_ids.
    m, cv, f, o, bi = (t.to(dev) for t in make_problem(50, 2, 2, 16, 16, torch.float32, 1))
    bi[17] = 5
    try:
        forward(m, cv, f, o, bi, 2, 16, 16, 'alpha')
        print('bad batch id: FAILED (no error)')
        failures.append('bad batch id')
    except RuntimeError as exc:
        good = 'batch_ids[17] = 5' in str(exc)
        print(f'bad batch id: {"ok" if good else "FAILED"}: {str(exc).splitlines()[0][:160]}')
        if not good:
            failures.append('bad batch id message')

    print('compare: ' + ('all ok' if not failures else 'FAILURES: ' + '; '.join(failures)))
    return 1 if failures else 0


def timed(fn: Callable[[], object], reps: int = 10) -> float:
    fn()
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    torch.cuda.synchronize()
    return (time.perf_counter() - t0) / reps * 1e3


def cmd_time() -> int:
    load_ops()
    dev = torch.device('cuda')
    print(f'{"problem":48s} {"forward ms":>11s} {"backward ms":>12s}')
    for n, c, b, h, w, dt, blend in [
        (50_000, 128, 1, 200, 200, torch.float32, 'alpha'),
        (200_000, 128, 4, 200, 200, torch.float32, 'alpha'),
        (200_000, 128, 4, 200, 200, torch.float32, 'sum'),
        (200_000, 64, 4, 200, 200, torch.float32, 'alpha'),
        (200_000, 80, 4, 200, 200, torch.float32, 'alpha'),
    ]:
        m, cv, f, o, bi = (t.to(dev) for t in make_problem(n, c, b, h, w, dt, seed=3))
        out, ft, nc = forward(m, cv, f, o, bi, b, h, w, blend)
        gout = torch.randn_like(out)
        t_f = timed(lambda: forward(m, cv, f, o, bi, b, h, w, blend))
        t_b = timed(lambda: backward(gout, m, cv, f, o, bi, ft, nc, b, h, w, blend))
        name = f'N={n} C={c} B={b} {h}x{w} {str(dt)[6:]} {blend}'
        print(f'{name:48s} {t_f:11.3f} {t_b:12.3f}')
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('command', choices=['env', 'compare', 'time'])
    parser.add_argument('--device', default='cuda',
                        help='device compared with the CPU by `compare` (cpu: self-test)')
    args = parser.parse_args()
    if args.command == 'compare':
        return cmd_compare(args.device)
    return {'env': cmd_env, 'time': cmd_time}[args.command]()


if __name__ == '__main__':
    sys.exit(main())
