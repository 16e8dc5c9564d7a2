"""Compare two builds of the op: alternated timings and, optionally, bit-identical outputs.

Each ROOT is a checkout with its ``ops/_C*.so`` built (e.g. ``git worktree add /tmp/old REV``
and ``python setup.py build_ext --inplace`` there). The two libraries register the same op
names, so each measurement runs in its own process: round by round, build A then build B, on
the inputs of ``benchmark_rasterize.py`` (10,080 Gaussians). A cell is the minimum thread CPU
time of ``--calls`` raw ``torch.ops.gaussian_lss`` forward / backward calls on one thread,
which is robust on a shared machine (see docs/ops.md); alternating rounds exposes the drift.

With ``--check-bits`` both builds also write out, final_T and the four gradients for the
benchmark inputs (both cases, every grid, both blends) and for random thin, tilted Gaussians
(float32 and float64, 3 samples), and every tensor must be equal bit for bit.

Usage (from the repo root):
    python tools/analysis_tools/compare_builds.py ROOT_A ROOT_B [--rounds 2] [--channels 128]
        [--cases sharp,wide] [--grids 50,100,200] [--check-bits]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

_WORKER = r'''
import json, sys, time, torch
root, mode, arg = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
import importlib, os
# The worker runs in ROOT (its working directory, which `python -c` puts first on sys.path):
# what it imports is that checkout's, the benchmark's inputs included (tools/analysis_tools/,
# or tools/benchmarks/ in checkouts from before the move).
br = importlib.import_module(
    'tools.analysis_tools.benchmark_rasterize'
    if os.path.isfile('tools/analysis_tools/benchmark_rasterize.py')
    else 'tools.benchmarks.benchmark_rasterize')
# The op package of that checkout: gaussianlss_ops (its root's shim), or `ops` in checkouts from
# before the rename (decided by the file, not by trying: an installed gaussianlss_ops would be
# another checkout's).
_pkg = 'gaussianlss_ops' if os.path.isfile(os.path.join(root, 'gaussianlss_ops.py')) else 'ops'
_extension = importlib.import_module(_pkg + '._extension')
_extension.ensure_loaded()
_fwd, _bwd = (torch.ops.gaussian_lss.rasterize_bev_gaussians_forward,
              torch.ops.gaussian_lss.rasterize_bev_gaussians_backward)
# Builds before the explicit forward -> backward state return 3 outputs; the builds with the
# opaque state handle a 4th; later ones the tile lists (tile_offsets, flatten_ids) as the 4th
# and 5th. Whatever follows the first three the backward takes as its last arguments.


def fwd(*args):
    res = _fwd(*args)
    return tuple(res[:3]), tuple(res[3:])


def bwd(*args, state=()):
    return _bwd(*args, *state)


torch.set_num_threads(1)
if mode == 'time':
    res = {}
    for case in arg['cases']:
        inp = br.make_inputs(case, arg['channels'])
        for grid in arg['grids']:
            m, c, f, o, b = br.bev_gaussians(inp, grid, torch.device('cpu'))
            g = torch.randn(1, arg['channels'], grid, grid)
            best_f = best_b = float('inf')
            for _ in range(arg['calls']):
                t0 = time.thread_time()
                (out, T, nc), st = fwd(m, c, f, o, b, 1, grid, grid, 'alpha')
                t1 = time.thread_time()
                bwd(g, m, c, f, o, b, T, nc, 1, grid, grid, 'alpha', state=st)
                t2 = time.thread_time()
                best_f, best_b = min(best_f, t1 - t0), min(best_b, t2 - t1)
            res[f'{case} {grid}'] = (best_f * 1e3, best_b * 1e3)
    print(json.dumps(res))
else:
    def run(m, c, f, o, b, B, H, W, blend):
        (out, T, nc), st = fwd(m, c, f, o, b, B, H, W, blend)
        g = torch.randn(out.shape, generator=torch.Generator().manual_seed(1), dtype=out.dtype)
        return [out, T] + list(bwd(g, m, c, f, o, b, T, nc, B, H, W, blend, state=st))
    res = {}
    for case in ('sharp', 'wide'):
        inp = br.make_inputs(case, 32)
        for grid in arg['grids']:
            for blend in ('alpha', 'sum'):
                res[f'{case} {grid} {blend}'] = run(
                    *br.bev_gaussians(inp, grid, torch.device('cpu')), 1, grid, grid, blend)
    gen = torch.Generator().manual_seed(5)
    for dt in (torch.float32, torch.float64):
        n = 3000
        m = torch.rand(n, 2, generator=gen, dtype=dt) * torch.tensor([70., 50.], dtype=dt) - 5
        a = torch.rand(n, generator=gen, dtype=dt) * 3.14
        l1 = torch.rand(n, generator=gen, dtype=dt) * 30 + 0.01
        l2 = torch.rand(n, generator=gen, dtype=dt) * 0.5 + 0.001
        ca, sa = a.cos(), a.sin()
        c = torch.stack([l1 * ca * ca + l2 * sa * sa, (l1 - l2) * ca * sa,
                         l1 * sa * sa + l2 * ca * ca], 1)
        f = torch.randn(n, 5, generator=gen, dtype=dt)
        o = torch.rand(n, generator=gen, dtype=dt)
        b = torch.randint(0, 3, (n,), generator=gen)
        for blend in ('alpha', 'sum'):
            res[f'random {dt} {blend}'] = run(m, c, f, o, b, 3, 41, 61, blend)
    torch.save(res, arg['out'])
'''


def _worker(root: str, mode: str, arg: dict) -> str:
    env = dict(os.environ, OMP_NUM_THREADS='1')
    proc = subprocess.run([sys.executable, '-c', _WORKER, root, mode, json.dumps(arg)],
                          capture_output=True, text=True, env=env, cwd=root)
    if proc.returncode != 0:
        raise SystemExit(f'build {root}: the worker failed:\n{proc.stderr[-3000:]}')
    return proc.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('roots', nargs=2, metavar='ROOT', help='checkouts with ops/_C built')
    ap.add_argument('--rounds', type=int, default=2)
    ap.add_argument('--calls', type=int, default=7, help='calls per cell (min is kept)')
    ap.add_argument('--channels', type=int, default=128)
    ap.add_argument('--cases', default='sharp,wide')
    ap.add_argument('--grids', default='50,100,200')
    ap.add_argument('--check-bits', action='store_true')
    args = ap.parse_args(argv)
    roots = [str(Path(r).resolve()) for r in args.roots]
    grids = [int(g) for g in args.grids.split(',')]
    status = 0
    if args.check_bits:
        import torch
        with tempfile.TemporaryDirectory() as tmp:
            saved = []
            for k, root in enumerate(roots):
                out = os.path.join(tmp, f'{k}.pt')
                _worker(root, 'bits', dict(grids=grids, out=out))
                saved.append(torch.load(out))
        bad = [f'{key}: output {i}' for key, ts in saved[0].items()
               for i, (a, b) in enumerate(zip(ts, saved[1][key])) if not torch.equal(a, b)]
        print(f'bits: {len(saved[0])} problems, {len(bad)} tensors differ' +
              ''.join(f'\n  {b}' for b in bad))
        status = 1 if bad else 0
    arg = dict(cases=args.cases.split(','), grids=grids, channels=args.channels,
               calls=args.calls)
    runs = []  # (round, build index, results)
    for r in range(args.rounds):
        for k, root in enumerate(roots):
            runs.append((r, k, json.loads(_worker(root, 'time', arg))))
    head = ['case', 'grid'] + [f'{"AB"[k]}, round {r + 1}' for r, k, _ in runs]
    print(f'A = {roots[0]}\nB = {roots[1]}\n'
          f'forward / backward ms, min thread CPU time of {args.calls} calls, one thread, '
          f'C = {args.channels}\n')
    print('| ' + ' | '.join(head) + ' |\n|' + '---|' * len(head))
    for key in runs[0][2]:
        case, grid = key.split()
        cells = [f'{res[key][0]:.2f} / {res[key][1]:.2f}' for _, _, res in runs]
        print(f'| {case} | {grid}x{grid} | ' + ' | '.join(cells) + ' |')
    return status


if __name__ == '__main__':
    sys.exit(main())
