"""Bit-identity check of the CPU kernel across a code change, for each ISA variant.

``save OUT.pt`` runs the op (forward, then the backward through autograd) with
``GAUSSIAN_LSS_CPU_ISA=avx512``, ``avx2`` and ``base`` (one process each) on the benchmark's
inputs (both depth cases, 50/100/200 grids, both blends, C = 32) and on random thin, tilted
Gaussians (float32 and float64, 3 samples of a 41 x 61 grid, C = 5 and 37), and stores out,
final_T, n_contrib and the four gradients. ``compare OUT.pt`` recomputes them with the
current build and reports, per ISA, how many tensors differ in any bit. Only the public
Python API is used (``rasterize_bev_gaussians_with_state`` + ``torch.autograd.grad``), so a
file saved with one schema of the raw ops can be compared against a build with another.

Usage (from the repo root, with ops/_C*.so built):
    python tools/analysis_tools/check_cpu_bits.py save /tmp/before.pt
    ... change and rebuild ...
    python tools/analysis_tools/check_cpu_bits.py compare /tmp/before.pt
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ISAS = ('avx512', 'avx2', 'base')

_WORKER = r'''
import sys, torch
import importlib, os
# The worker runs in the checkout sys.argv[2] (its working directory, which `python -c` puts
# first on sys.path): what it imports is that checkout's, the benchmark's inputs included
# (tools/analysis_tools/, or tools/benchmarks/ in checkouts from before the move).
br = importlib.import_module(
    'tools.analysis_tools.benchmark_rasterize'
    if os.path.isfile('tools/analysis_tools/benchmark_rasterize.py')
    else 'tools.benchmarks.benchmark_rasterize')
# The op package of that checkout: gaussianlss_ops (its root's shim), or `ops` in checkouts from
# before the rename (decided by the file, not by trying: an installed gaussianlss_ops would be
# another checkout's).
_pkg = importlib.import_module(
    'gaussianlss_ops' if os.path.isfile(os.path.join(sys.argv[2], 'gaussianlss_ops.py')) else 'ops')
_extension = importlib.import_module(_pkg.__name__ + '._extension')
rasterize_bev_gaussians_with_state = _pkg.rasterize_bev_gaussians_with_state
_extension.ensure_loaded()
torch.set_num_threads(2)


def run(m, c, f, o, b, B, H, W, blend):
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out, T, nc = rasterize_bev_gaussians_with_state(*leaves, b, B, H, W, blend)
    g = torch.randn(out.shape, generator=torch.Generator().manual_seed(1), dtype=out.dtype)
    grads = torch.autograd.grad(out, leaves, g)
    return [t.detach() for t in (out, T, nc, *grads)]


res = {'isa': torch.ops.gaussian_lss._cpu_kernel_isa()}
for case in ('sharp', 'wide'):
    inp = br.make_inputs(case, 32)
    for grid in (50, 100, 200):
        for blend in ('alpha', 'sum'):
            res[f'{case} {grid} {blend}'] = run(
                *br.bev_gaussians(inp, grid, torch.device('cpu')), 1, grid, grid, blend)
gen = torch.Generator().manual_seed(5)
for dt in (torch.float32, torch.float64):
    for C in (5, 37):
        n = 3000
        m = torch.rand(n, 2, generator=gen, dtype=dt) * torch.tensor([70., 50.], dtype=dt) - 5
        a = torch.rand(n, generator=gen, dtype=dt) * 3.14
        l1 = torch.rand(n, generator=gen, dtype=dt) * 30 + 0.01
        l2 = torch.rand(n, generator=gen, dtype=dt) * 0.5 + 0.001
        ca, sa = a.cos(), a.sin()
        c = torch.stack([l1 * ca * ca + l2 * sa * sa, (l1 - l2) * ca * sa,
                         l1 * sa * sa + l2 * ca * ca], 1)
        f = torch.randn(n, C, generator=gen, dtype=dt)
        o = torch.rand(n, generator=gen, dtype=dt)
        b = torch.randint(0, 3, (n,), generator=gen)
        for blend in ('alpha', 'sum'):
            res[f'random {dt} C={C} {blend}'] = run(m, c, f, o, b, 3, 41, 61, blend)
torch.save(res, sys.argv[1])
'''

NAMES = ('out', 'final_T', 'n_contrib', 'grad_means', 'grad_covs', 'grad_features',
         'grad_opacities')


def collect(root: Path) -> dict:
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for isa in ISAS:
            path = os.path.join(tmp, f'{isa}.pt')
            env = dict(os.environ, GAUSSIAN_LSS_CPU_ISA=isa, OMP_NUM_THREADS='2')
            proc = subprocess.run([sys.executable, '-c', _WORKER, path, str(root)], env=env,
                                  capture_output=True, text=True, cwd=str(root))
            if proc.returncode != 0:
                raise SystemExit(f'{isa}: the worker failed:\n{proc.stderr[-3000:]}')
            import torch
            results[isa] = torch.load(path)
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('mode', choices=('save', 'compare'))
    ap.add_argument('path')
    ap.add_argument('--root', default=str(REPO), help='checkout with ops/_C built')
    args = ap.parse_args(argv)
    import torch
    now = collect(Path(args.root).resolve())
    if args.mode == 'save':
        torch.save(now, args.path)
        print(f'saved {sum(len(v) - 1 for v in now.values())} cases '
              f'({", ".join(k + ": ran " + v["isa"] for k, v in now.items())}) to {args.path}')
        return 0
    before = torch.load(args.path)
    status = 0
    for isa in ISAS:
        ref, got = before[isa], now[isa]
        assert ref['isa'] == got['isa'], (isa, ref['isa'], got['isa'])
        cases = [k for k in ref if k != 'isa']
        bad = [f'{k}: {NAMES[i]}' for k in cases
               for i, (a, b) in enumerate(zip(ref[k], got[k]))
               if not (a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b))]
        bad += [f'{k}: missing' for k in cases if k not in got]
        n = sum(len(ref[k]) for k in cases)
        print(f'{isa} (ran {got["isa"]}): {len(cases)} cases, {n} tensors, '
              f'{len(bad)} differ' + ''.join(f'\n  {b}' for b in bad))
        status |= bool(bad)
    return int(status)


if __name__ == '__main__':
    sys.exit(main())
