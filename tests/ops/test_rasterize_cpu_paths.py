"""Tests of the CPU kernel's internal code paths against the PyTorch reference.

The CPU kernel works band by band (a row of 16 x 16 tiles of one sample): it composites
every tile of the band, writes the band out channel plane by channel plane, and in the
backward gathers grad_out for the tiles that have something to walk. Each Gaussian's row
spans (the columns its cut ellipse covers on each row) are computed once per call and bin it
to exactly the tiles they touch; a Gaussian's first entry writes its feature gradient
directly and later entries go through per-entry slots; the traversal order comes from stable
radix passes (opacity, then sample); the hot functions exist per ISA (AVX-512, AVX2,
baseline). Each test below is built so that one of these paths is exercised where a mistake
would show up as a mismatch with the reference (or, for the ISA variants, between them).
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gaussianlss_ops import _extension
from gaussianlss_ops import rasterize_bev_gaussians, rasterize_bev_gaussians_with_state
from gaussianlss_ops.reference import rasterize_bev_gaussians_reference, reference_forward
from op_test_utils import assert_same_bits_across_thread_counts

pytestmark = pytest.mark.skipif(not _extension.has_ops(),
                                reason='ops/_C*.so is not built (setup.py build_ext --inplace)')


def elongated_gaussians(n: int, channels: int, height: int, width: int, batch: int,
                        dtype=torch.float64, seed: int = 0):
    """Thin Gaussians (sigma 3-12 px along, 0.3-0.7 px across) at random angles: their boxes
    span several tiles while the ellipse crosses only part of each tile's rows."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 2, generator=g, dtype=dtype) * torch.tensor(
        [width + 8.0, height + 8.0], dtype=dtype) - 4.0
    major = (3.0 + 9.0 * torch.rand(n, generator=g, dtype=dtype)) ** 2
    minor = (0.3 + 0.4 * torch.rand(n, generator=g, dtype=dtype)) ** 2
    th = math.pi * torch.rand(n, generator=g, dtype=dtype)
    c, s = torch.cos(th), torch.sin(th)
    covs = torch.stack([major * c * c + minor * s * s, (major - minor) * c * s,
                        major * s * s + minor * c * c], 1)
    feats = torch.randn(n, channels, generator=g, dtype=dtype)
    opac = 0.05 + 0.95 * torch.rand(n, generator=g, dtype=dtype)
    bids = torch.randint(0, batch, (n,), generator=g)
    return means, covs, feats, opac, bids


def assert_grads_match(leaves, ref_leaves, cot, out, ref, rtol, atol):
    grads = torch.autograd.grad(out, leaves, cot)
    ref_grads = torch.autograd.grad(ref, ref_leaves, cot.to(ref.dtype))
    for name, a, r in zip(('means', 'covs', 'features', 'opacities'), grads, ref_grads):
        assert r.abs().max() > 0, name
        torch.testing.assert_close(a.to(r.dtype), r, rtol=rtol, atol=atol,
                                   msg=lambda s: f'{name}: {s}')


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_elongated_gaussians_across_tiles(blend):
    # 70 x 53: partial tiles on both edges; B = 3. Thin rotated Gaussians cover many tiles,
    # so the per-tile row narrowing, the first-entry gradient rows and the multi-entry
    # reduction are all used.
    B, H, W, C = 3, 53, 70, 6
    m, c, f, o, b = elongated_gaussians(150, C, H, W, B, seed=1)
    radius = torch.ceil(3 * torch.sqrt(torch.linalg.eigvalsh(torch.stack(
        [torch.stack([c[:, 0], c[:, 1]], 1), torch.stack([c[:, 1], c[:, 2]], 1)], 1))[:, 1]))
    assert (radius > 16).float().mean() > 0.3  # most boxes span several tiles
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(*leaves, b, B, H, W, blend)
    ref, ref_t = reference_forward(m, c, f, o, b, B, H, W, blend)
    torch.testing.assert_close(out.detach(), ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(final_t, ref_t, rtol=1e-10, atol=1e-12)
    assert ((n_contrib > 0) == (ref.abs().sum(1) > 0)).all()
    ref_leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    ref_out = rasterize_bev_gaussians_reference(*ref_leaves, b, B, H, W, blend)
    cot = torch.randn(out.shape, dtype=out.dtype, generator=torch.Generator().manual_seed(2))
    assert_grads_match(leaves, ref_leaves, cot, out, ref_out, rtol=1e-8, atol=1e-9)


def test_elongated_float32_vectorised_band_paths():
    # float32, C = 37 (two 16-channel blocks + tail), W = 45 (a 13-column right tile):
    # the masked band write-out and the masked band gather of grad_out. Tolerances are
    # float32 ones for conics up to ~11 px^-2 (the thin axis amplifies rounding of d).
    B, H, W, C = 2, 40, 45, 37
    m, c, f, o, b = elongated_gaussians(120, C, H, W, B, dtype=torch.float32, seed=3)
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out = rasterize_bev_gaussians(*leaves, b, B, H, W)
    ref_leaves = [t.detach().double().requires_grad_() for t in (m, c, f, o)]
    ref = rasterize_bev_gaussians_reference(*ref_leaves, b, B, H, W)
    torch.testing.assert_close(out.double(), ref, rtol=1e-4, atol=1e-4)
    cot = torch.randn(out.shape, generator=torch.Generator().manual_seed(4))
    assert_grads_match(leaves, ref_leaves, cot, out, ref, rtol=1e-3, atol=1e-3)


def test_coarse_grid_long_tile_lists():
    # Many Gaussians on one band of two tiles (the second 4 columns wide): lists of ~1000
    # entries, early stops, and a band scheduler with a single unit per sample.
    B, H, W, C = 2, 9, 20, 5
    g = torch.Generator().manual_seed(5)
    n = 1500
    m = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H])
    a = 0.5 + 4 * torch.rand(n, generator=g, dtype=torch.float64)
    covs = torch.stack([a, 0.2 * a * torch.rand(n, generator=g, dtype=torch.float64), a], 1)
    f = torch.randn(n, C, generator=g, dtype=torch.float64)
    o = 0.05 + 0.3 * torch.rand(n, generator=g, dtype=torch.float64)
    b = torch.randint(0, B, (n,), generator=g)
    leaves = [t.clone().requires_grad_() for t in (m, covs, f, o)]
    out, final_t, _ = rasterize_bev_gaussians_with_state(*leaves, b, B, H, W)
    ref, ref_t = reference_forward(m, covs, f, o, b, B, H, W)
    torch.testing.assert_close(out.detach(), ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(final_t, ref_t, rtol=1e-10, atol=1e-12)
    assert (final_t < 1e-3).float().mean() > 0.5  # most pixels stopped early
    ref_leaves = [t.clone().requires_grad_() for t in (m, covs, f, o)]
    ref_out = rasterize_bev_gaussians_reference(*ref_leaves, b, B, H, W)
    cot = torch.randn(out.shape, dtype=out.dtype, generator=torch.Generator().manual_seed(6))
    assert_grads_match(leaves, ref_leaves, cot, out, ref_out, rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize('dtype', [torch.float32, torch.float64])
def test_order_with_equal_and_nearly_equal_opacities_across_samples(dtype):
    # Opacities in a few exact-tie groups and neighbours one ulp apart, samples interleaved:
    # the radix passes must give (sample, opacity descending, index) exactly.
    B, H, W, C = 3, 20, 20, 3
    g = torch.Generator().manual_seed(7)
    n = 300
    m = torch.rand(n, 2, generator=g, dtype=dtype) * 20
    covs = torch.tensor([4.0, 0.5, 3.0], dtype=dtype).repeat(n, 1)
    f = torch.randn(n, C, generator=g, dtype=dtype)
    base = torch.tensor([0.3, 0.6, 0.9], dtype=dtype)[torch.randint(0, 3, (n,), generator=g)]
    ulp = torch.nextafter(base, torch.ones_like(base)) - base
    o = base + ulp * torch.randint(0, 3, (n,), generator=g).to(dtype)
    b = torch.randint(0, B, (n,), generator=g)
    out, final_t, _ = rasterize_bev_gaussians_with_state(m, covs, f, o, b, B, H, W)
    ref, ref_t = reference_forward(m.double(), covs.double(), f.double(), o.double(), b, B, H,
                                   W)
    tol = 1e-10 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out.double(), ref, rtol=tol, atol=tol)
    torch.testing.assert_close(final_t.double(), ref_t, rtol=tol, atol=tol)


def test_empty_bands_and_tiles():
    # Sample 0 has Gaussians only in its top-left tile, sample 1 only in its bottom band,
    # sample 2 none: every other band/tile must come out as zeros, T = 1, n_contrib = 0,
    # and the backward must skip them without touching the gradients of the others.
    B, H, W, C = 3, 64, 48, 4
    g = torch.Generator().manual_seed(8)
    m0 = 2 + 10 * torch.rand(20, 2, generator=g, dtype=torch.float64)
    m1 = torch.stack([48 * torch.rand(20, generator=g, dtype=torch.float64),
                      52 + 10 * torch.rand(20, generator=g, dtype=torch.float64)], 1)
    m = torch.cat([m0, m1])
    covs = torch.tensor([1.0, 0.2, 0.8], dtype=torch.float64).repeat(40, 1)
    f = torch.randn(40, C, generator=g, dtype=torch.float64)
    o = 0.2 + 0.7 * torch.rand(40, generator=g, dtype=torch.float64)
    b = torch.cat([torch.zeros(20, dtype=torch.int64), torch.ones(20, dtype=torch.int64)])
    leaves = [t.clone().requires_grad_() for t in (m, covs, f, o)]
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(*leaves, b, B, H, W)
    assert (out[0, :, 16:] == 0).all() and (out[0, :, :, 16:] == 0).all()
    assert (out[1, :, :48] == 0).all() and (out[2] == 0).all()
    assert (final_t[2] == 1).all() and (n_contrib[2] == 0).all()
    assert (n_contrib[0, 16:] == 0).all() and (n_contrib[1, :48] == 0).all()
    ref_leaves = [t.clone().requires_grad_() for t in (m, covs, f, o)]
    ref = rasterize_bev_gaussians_reference(*ref_leaves, b, B, H, W)
    torch.testing.assert_close(out.detach(), ref.detach(), rtol=1e-10, atol=1e-10)
    cot = torch.randn(out.shape, dtype=out.dtype, generator=torch.Generator().manual_seed(9))
    assert_grads_match(leaves, ref_leaves, cot, out, ref, rtol=1e-8, atol=1e-9)


def test_band_scheduling_deterministic_across_thread_counts():
    # Elongated Gaussians (multi-entry gradients) on 3 samples x 4 bands: the same bits for
    # one and several threads.
    m, c, f, o, b = elongated_gaussians(200, 20, 64, 50, 3, dtype=torch.float32, seed=10)
    cot = torch.randn(3, 20, 64, 50, generator=torch.Generator().manual_seed(11))
    assert_same_bits_across_thread_counts(m, c, f, o, b, 3, 64, 50, cot,
                                          (1, max(3, torch.get_num_threads())))


def test_interleaved_forward_backward_pairs_get_their_own_binning():
    # The CPU forward hands its tile lists to the backward in the op's tile_offsets /
    # flatten_ids outputs, which autograd saves with the other outputs (and the kernels reuse
    # pooled work buffers). Forward A, forward B, backward A, backward B must give the
    # gradients of running each pair on its own.
    B, H, W, C = 2, 40, 40, 8
    a_in = elongated_gaussians(150, C, H, W, B, dtype=torch.float32, seed=12)
    b_in = (a_in[0] + torch.tensor([3.0, -2.0]), *a_in[1:])  # same sizes, other binning
    cot = torch.randn(B, C, H, W, generator=torch.Generator().manual_seed(13))

    def forward(inp):
        leaves = [t.clone().requires_grad_() for t in inp[:4]]
        return leaves, rasterize_bev_gaussians(*leaves, inp[4], B, H, W)

    def grads(leaves, out):
        return torch.autograd.grad(out, leaves, cot)

    alone = [grads(*forward(inp)) for inp in (a_in, b_in)]
    pair_a, pair_b = forward(a_in), forward(b_in)
    interleaved = [grads(*pair_a), grads(*pair_b)]
    for got, ref in zip(interleaved, alone):
        for g, r in zip(got, ref):
            assert torch.equal(g, r)
    assert not torch.equal(alone[0][0], alone[1][0])


def test_backward_walks_the_given_lists_and_bins_again_without():
    # Raw ops: tile_offsets / flatten_ids / row_spans are plain tensors with the documented
    # meaning (ops/csrc/rasterize_bev_gaussians.h), checked here; the backward walks the lists
    # it is given (B's lists with A's inputs of the same sizes give other gradients) and,
    # without them (or without the row spans), prepares again: the same bits as with the
    # forward's own tensors (or copies of them). Tensors that could make the walk read out of
    # bounds are errors.
    op = torch.ops.gaussian_lss
    B, H, W, C = 2, 40, 40, 8
    N = 150
    m, c, f, o, b = elongated_gaussians(N, C, H, W, B, dtype=torch.float32, seed=12)
    cot = torch.randn(B, C, H, W, generator=torch.Generator().manual_seed(13))
    out, t, n, offsets, ids, rows = op.rasterize_bev_gaussians_forward(m, c, f, o, b, B, H, W,
                                                                       'alpha')
    assert offsets.shape == (B, 3, 3)
    assert offsets.dtype == ids.dtype == rows.dtype == torch.int32 and ids.dim() == rows.dim() == 1
    starts = offsets.flatten().long()
    ends = torch.cat([starts[1:], starts.new_tensor([ids.numel()])])
    assert starts[0] == 0 and (ends >= starts).all()
    assert ((ids >= 0) & (ids < N)).all()
    header = rows[:3 * N].view(N, 3).long()
    spans = rows[3 * N:].view(-1, 2).long()
    reaches = header[:, 0] <= header[:, 1]
    for tile in range(B * 9):
        lst = ids[starts[tile]:ends[tile]].long()
        assert (b[lst] == tile // 9).all()  # a tile's list holds its sample's Gaussians ...
        assert len(set(lst.tolist())) == len(lst)  # ... once each, in compositing order:
        assert (o[lst][1:] <= o[lst][:-1]).all()  # by descending opacity
        assert reaches[lst].all()
        ty, tx = (tile % 9) // 3, tile % 3
        assert n[tile // 9, 16 * ty:16 * ty + 16, 16 * tx:16 * tx + 16].max() <= len(lst)
        for g in lst.tolist():  # each listed Gaussian has a candidate pixel in the tile
            r0, r1, s = header[g].tolist()
            rr = torch.arange(max(r0, 16 * ty), min(r1, 16 * ty + 15) + 1)
            lo, hi = spans[s + rr - r0].unbind(1)
            assert ((lo <= hi) & (hi >= 16 * tx) & (lo <= 16 * tx + 15)).any()
    r0, r1, s = header[reaches].unbind(1)
    assert (r0 >= 0).all() and (r1 < H).all() and (s + r1 - r0 < len(spans)).all()
    moved = m + torch.tensor([3.0, -2.0])
    other = op.rasterize_bev_gaussians_forward(moved, c, f, o, b, B, H, W, 'alpha')[3:]
    own = op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha',
                                              offsets, ids, rows)
    for given in ((), (offsets, ids), (offsets.clone(), ids.clone(), rows.clone()),
                  (None, None, None), (offsets, ids, rows[:0])):
        fresh = op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha',
                                                    *given)
        for a, r in zip(own, fresh):
            assert torch.equal(a, r)
    wrong = op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha',
                                                *other)
    assert not torch.equal(wrong[0], own[0])
    with pytest.raises(ValueError, match=r'given together'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha', offsets)
    bad_ids = ids.clone()
    bad_ids[5] = N
    with pytest.raises(ValueError, match=r'flatten_ids must lie in \[0, N = 150\), got '
                                         r'flatten_ids\[5\] = 150'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha', offsets,
                                            bad_ids)
    bad_offsets = offsets.clone()
    bad_offsets[0, 1, 1] = ids.numel() + 1
    with pytest.raises(ValueError, match=r'tile_offsets must be non-decreasing in \[0, E'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha',
                                            bad_offsets, ids)
    with pytest.raises(ValueError, match=r'tile_offsets must have shape'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha',
                                            offsets[:1], ids)
    g = int(reaches.nonzero()[0])
    bad_rows = rows.clone()
    bad_rows[3 * g + 2] = len(spans)
    with pytest.raises(ValueError, match=rf'row_spans of Gaussian {g} .* do not fit'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha', offsets,
                                            ids, bad_rows)
    with pytest.raises(ValueError, match=r'row_spans must hold 3 N \+ 2 R int32'):
        op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, B, H, W, 'alpha', offsets,
                                            ids, rows[:3 * N - 1])


_ISA_SCRIPT = r"""
import sys, torch
from gaussianlss_ops import _extension
sys.path.insert(0, sys.argv[2])
from test_rasterize_cpu_paths import elongated_gaussians
_extension.ensure_loaded()
op = torch.ops.gaussian_lss
results = [op._cpu_kernel_isa()]
# C = 1, 17 and 40: the write-out/gather's 16- (AVX-512) and 8-channel (AVX2) blocks and
# their tails, and the dot's 32-element steps and tail; 96 and 128 (the models' C): whole
# blocks only; a 37-column grid: partial right-edge tiles; float32 and float64, both blends.
for dtype, C in ((torch.float32, 1), (torch.float32, 17), (torch.float32, 40),
                 (torch.float32, 96), (torch.float32, 128), (torch.float64, 17)):
    m, c, f, o, b = elongated_gaussians(120, C, 35, 37, 2, dtype=dtype, seed=C)
    for blend in ('alpha', 'sum'):
        out, t, n, *lists = op.rasterize_bev_gaussians_forward(m, c, f, o, b, 2, 35, 37, blend)
        cot = torch.randn(out.shape, generator=torch.Generator().manual_seed(3), dtype=dtype)
        grads = op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, 2, 35, 37, blend,
                                                    *lists)
        results.append([out, t, n, *lists, *grads])
# Hostile inputs (op_test_utils.hostile_gaussians: extreme and degenerate covariances, means
# far off the grid, opacities 0 / 1, duplicates): the same bits on every variant too.
from op_test_utils import hostile_gaussians
gen = torch.Generator().manual_seed(5)
for dtype in (torch.float32, torch.float64):
    m, c, f, o, b, _ = hostile_gaussians(gen, 64, 19, 21, 17, dtype)
    for blend in ('alpha', 'sum'):
        out, t, n, *lists = op.rasterize_bev_gaussians_forward(m, c, f, o, b, 64, 19, 21,
                                                               blend)
        cot = torch.randn(out.shape, generator=gen, dtype=torch.float64).to(dtype)
        grads = op.rasterize_bev_gaussians_backward(cot, m, c, f, o, b, t, n, 64, 19, 21, blend,
                                                    *lists)
        results.append([out, t, n, *lists, *grads])
torch.save(results, sys.argv[1])
"""


def _run_isa(isa: str, out: Path) -> subprocess.CompletedProcess:
    here = Path(__file__).resolve().parent
    env = dict(os.environ, GAUSSIAN_LSS_CPU_ISA=isa,
               PYTHONPATH=os.pathsep.join([str(here.parents[1]), os.environ.get('PYTHONPATH', '')]))
    return subprocess.run([sys.executable, '-c', _ISA_SCRIPT, str(out), str(here)], env=env,
                          capture_output=True, text=True, timeout=300)


def test_isa_variants_give_identical_bits(tmp_path):
    # Every per-ISA variant (tile loops, write-out, gather, preparation) must give the same
    # bits; GAUSSIAN_LSS_CPU_ISA lowers the variant so that this machine runs each one it can.
    runs, ran = {}, {}
    for isa in ('avx512', 'avx2', 'base'):
        path = tmp_path / f'{isa}.pt'
        proc = _run_isa(isa, path)
        assert proc.returncode == 0, proc.stderr[-2000:]
        ran[isa], *runs[isa] = torch.load(path)
    # The override lowers the choice, never raises it: each run used the lower of what it
    # asked for and what the CPU has (the 'avx512' run reports the latter).
    order = ('base', 'avx2', 'avx512')
    for isa in order:
        expected = order[min(order.index(isa), order.index(ran['avx512']))]
        assert ran[isa] == expected, (isa, ran)
    for isa in ('avx2', 'base'):
        for case, (got, ref) in enumerate(zip(runs[isa], runs['avx512'])):
            for k, (a, r) in enumerate(zip(got, ref)):
                assert torch.equal(a, r), f'{isa} differs from avx512: case {case}, output {k}'


def test_isa_override_rejects_unknown_values(tmp_path):
    proc = _run_isa('sse9', tmp_path / 'x.pt')
    assert proc.returncode != 0
    assert 'GAUSSIAN_LSS_CPU_ISA must be avx512, avx2 or base, got "sse9"' in proc.stderr
