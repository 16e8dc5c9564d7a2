"""The CUDA kernels (ops/csrc/cuda/*.cu, unchanged) run on the CPU under the CUDA emulation
(tests/ops/cuda_emulation/README.md), against the CPU kernel and the PyTorch reference.

The session fixture builds the emulation library (about a minute the first time, cached in
build/cuda_emulation/) and registers ``torch.ops.gaussian_lss_emulated.*``; a failed build
fails every test here (only a machine without a C++ compiler skips). ``pytest tests -k emulat``
selects exactly this module.

Agreement: the emulation evaluates the kernels' arithmetic with IEEE host arithmetic and glibc
``expf``, like the CPU kernel, so the forward (image, final_T, n_contrib) is compared bit for
bit; the backward's float atomics and warp sums add in another order than the CPU kernel, so
gradients are compared relative to their largest magnitude: 2e-5 (float32) / 1e-12 (float64),
three orders above the observed ~1e-7 / 1e-15 and far below what a wrong term gives.
"""
from __future__ import annotations

import math

import pytest
import torch

from gaussianlss_ops import _extension
from gaussianlss_ops.reference import reference_forward

import cuda_emulation_build
from op_test_utils import hostile_gaussians
from test_rasterize_bev_gaussians import random_gaussians

pytestmark = pytest.mark.skipif(not _extension.has_ops(),
                                reason='ops/_C*.so is not built (setup.py build_ext --inplace)')

GRAD_RTOL = {torch.float32: 2e-5, torch.float64: 1e-12}
# Reference (autograd through a dense PyTorch evaluation) against the kernels.
REF_RTOL = {torch.float32: 1e-4, torch.float64: 1e-10}


@pytest.fixture(scope='module')
def emulated():
    if cuda_emulation_build.compiler() is None:
        pytest.skip('no C++ compiler: the CUDA emulation cannot be built')
    # Any build error propagates: the tests fail, naming the compiler output.
    cuda_emulation_build.load_emulated_ops()
    _extension.ensure_loaded()
    ops = torch.ops.gaussian_lss_emulated
    ops.set_schedule(0)
    yield ops
    ops.set_schedule(0)


CPU = torch.ops.gaussian_lss


def forward_both(ops, inputs, batch, height, width, blend):
    emu = ops.rasterize_bev_gaussians_forward(*inputs, batch, height, width, blend)
    cpu = CPU.rasterize_bev_gaussians_forward(*inputs, batch, height, width, blend)
    return emu, cpu


def backward_both(ops, inputs, emu, cpu, cot, batch, height, width, blend):
    # Each backward walks its own forward's tile lists (tile_offsets, flatten_ids; row_spans is
    # the CPU kernel's, empty on CUDA); the emulated one also bins again without them, which
    # must give the same bits.
    assert emu[5].shape == (0,) and emu[5].dtype == torch.int32
    ge = ops.rasterize_bev_gaussians_backward(cot, *inputs, emu[1], emu[2], batch, height, width,
                                              blend, emu[3], emu[4], emu[5])
    rebinned = ops.rasterize_bev_gaussians_backward(cot, *inputs, emu[1], emu[2], batch, height,
                                                    width, blend)
    for g, r in zip(ge, rebinned):
        assert torch.equal(g, r)
    gc = CPU.rasterize_bev_gaussians_backward(cot, *inputs, cpu[1], cpu[2], batch, height, width,
                                              blend, cpu[3], cpu[4], cpu[5])
    return ge, gc


def assert_lists_valid(fwd, n, batch, height, width):
    """tile_offsets / flatten_ids as documented (ops/csrc/rasterize_bev_gaussians.h)."""
    off, ids = fwd[3], fwd[4]
    tiles = (batch, (height + 15) // 16, (width + 15) // 16)
    assert off.shape == tiles and off.dtype == torch.int32 and ids.dtype == torch.int32
    flat = off.flatten().long()
    assert flat[0] == 0 and (flat[1:] >= flat[:-1]).all() and flat[-1] <= ids.numel()
    assert ids.dim() == 1 and ((ids >= 0) & (ids < n)).all()


def assert_forward_identical(emu, cpu):
    for name, e, c in zip(('out', 'final_T'), emu[:2], cpu[:2]):
        assert e.dtype == c.dtype and e.shape == c.shape, name
        assert torch.equal(e, c), (name, (e - c).abs().max().item())
    # n_contrib is a position in each backend's own list, so only "none composited" compares.
    assert torch.equal(emu[2] == 0, cpu[2] == 0)


def assert_grads_close(got, expected, rtol, what=''):
    for name, g, e in zip(('means', 'covs', 'features', 'opacities'), got, expected):
        assert g.shape == e.shape and g.dtype == e.dtype, name
        assert torch.isfinite(g).all(), (what, name)
        scale = e.abs().max().item()
        err = (g - e).abs().max().item()
        assert err <= rtol * max(scale, 1e-30), (what, name, err, scale)


def check_against_cpu(ops, inputs, batch, height, width, blend, seed=1):
    emu, cpu = forward_both(ops, inputs, batch, height, width, blend)
    assert_forward_identical(emu, cpu)
    for fwd in (emu, cpu):
        assert_lists_valid(fwd, inputs[0].shape[0], batch, height, width)
    cot = torch.randn(emu[0].shape, generator=torch.Generator().manual_seed(seed),
                      dtype=torch.float64).to(emu[0].dtype)
    ge, gc = backward_both(ops, inputs, emu, cpu, cot, batch, height, width, blend)
    assert_grads_close(ge, gc, GRAD_RTOL[inputs[0].dtype])
    return emu, ge, cot


def check_against_reference(inputs, emu, grads, cot, batch, height, width, blend):
    dtype = inputs[0].dtype
    leaves = [t.clone().requires_grad_() for t in inputs[:4]]
    out, final_t = reference_forward(*leaves, inputs[4], batch, height, width, blend)
    torch.testing.assert_close(emu[0], out.detach(), rtol=REF_RTOL[dtype], atol=REF_RTOL[dtype])
    torch.testing.assert_close(emu[1], final_t, rtol=REF_RTOL[dtype], atol=REF_RTOL[dtype])
    ref_grads = torch.autograd.grad(out, leaves, cot, allow_unused=True)
    ref_grads = [torch.zeros_like(l) if g is None else g for g, l in zip(ref_grads, leaves)]
    assert_grads_close(grads, ref_grads, 10 * REF_RTOL[dtype], 'reference')


# ------------------------------------------------------------------------------------------
# Channel chunks (every chunk width 1/4/16/32, several chunks, partial last chunks), blends,
# dtypes.


@pytest.mark.parametrize('dtype', [torch.float32, torch.float64], ids=['f32', 'f64'])
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
@pytest.mark.parametrize('channels', [1, 3, 16, 32, 33, 96, 128, 256])
def test_emulated_cuda_matches_cpu_kernel_per_channel_count(emulated, channels, blend, dtype):
    # Few Gaussians for many channels: the backward does ~5 shuffles per channel and Gaussian.
    n = 40 if channels <= 33 else 12
    inputs = random_gaussians(n, channels, 20, 36, batch=2, dtype=dtype, seed=channels)
    check_against_cpu(emulated, inputs, 2, 20, 36, blend)


@pytest.mark.parametrize('dtype', [torch.float32, torch.float64], ids=['f32', 'f64'])
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_emulated_cuda_matches_reference(emulated, blend, dtype):
    inputs = random_gaussians(50, 5, 24, 40, batch=2, dtype=dtype, seed=3)
    emu, grads, cot = check_against_cpu(emulated, inputs, 2, 24, 40, blend)
    check_against_reference(inputs, emu, grads, cot, 2, 24, 40, blend)


# ------------------------------------------------------------------------------------------
# Grids: square sizes of the configs, non-multiples of the tile, non-square.


@pytest.mark.parametrize('height,width', [(16, 16), (50, 50), (100, 100), (200, 200), (7, 45),
                                          (33, 16)])
def test_emulated_cuda_grid_sizes(emulated, height, width):
    n = 30 if height * width <= 2500 else 60
    inputs = random_gaussians(n, 3, height, width, batch=1, dtype=torch.float32,
                              seed=height + width, var_range=(0.5, 20.0))
    check_against_cpu(emulated, inputs, 1, height, width, 'alpha')


# ------------------------------------------------------------------------------------------
# Edge cases.


def test_emulated_cuda_empty_samples_and_no_gaussians(emulated):
    inputs = list(random_gaussians(20, 4, 16, 24, batch=1, dtype=torch.float32, seed=5))
    inputs[4] = torch.where(inputs[4] == 0, 2, 0)  # samples 0 and 2 get everything, 1 nothing
    emu, _, _ = check_against_cpu(emulated, inputs, 3, 16, 24, 'alpha')
    assert torch.equal(emu[0][1], torch.zeros_like(emu[0][1]))
    assert torch.equal(emu[1][1], torch.ones_like(emu[1][1]))
    assert not emu[2][1].any()
    for blend in ('alpha', 'sum'):
        empty = random_gaussians(0, 3, 8, 8, dtype=torch.float32, seed=0)
        out, final_t, n_contrib, off, ids, _ = emulated.rasterize_bev_gaussians_forward(
            *empty, 2, 8, 8, blend)
        assert out.shape == (2, 3, 8, 8) and not out.any() and not n_contrib.any()
        assert torch.equal(final_t, torch.ones(2, 8, 8))
        assert off.shape == (2, 1, 1) and not off.any() and ids.shape == (0,)
        grads = emulated.rasterize_bev_gaussians_backward(torch.ones_like(out), *empty, final_t,
                                                          n_contrib, 2, 8, 8, blend, off, ids)
        assert [tuple(g.shape) for g in grads] == [(0, 2), (0, 3), (0, 3), (0,)]


def test_emulated_cuda_bad_batch_id_error(emulated):
    inputs = list(random_gaussians(10, 2, 8, 8, batch=2, dtype=torch.float32, seed=6))
    inputs[4][7] = 5
    inputs[4][3] = -1
    with pytest.raises(ValueError, match=r'forward \(CUDA emulation\): batch_ids must lie in '
                                         r'\[0, batch_size = 2\), got batch_ids\[3\] = -1'):
        emulated.rasterize_bev_gaussians_forward(*inputs, 2, 8, 8, 'alpha')
    with pytest.raises(TypeError, match=r'CUDA emulation\): batch_ids must be int64'):
        emulated.rasterize_bev_gaussians_forward(*inputs[:4], inputs[4].int(), 2, 8, 8, 'alpha')


def test_emulated_cuda_tile_borders_and_off_grid(emulated):
    # Means on tile edges (multiples of 16 px) and pixel edges, footprints that end exactly on
    # a tile border, Gaussians whose centre is off the grid but whose footprint reaches in, and
    # ones entirely outside (never binned).
    means = torch.tensor([[16.0, 16.0], [15.5, 16.5], [32.0, 8.0], [0.0, 0.0], [47.5, 31.5],
                          [-2.5, 10.0], [10.0, -3.0], [50.5, 20.0], [-40.0, 5.0], [5.0, 90.0],
                          [31.999, 16.001], [16.0, 0.5]])
    covs = torch.tensor([[4.0, 0.0, 4.0], [1.0, 0.2, 2.0], [9.0, -1.0, 3.0], [2.0, 0.0, 2.0],
                         [3.0, 1.0, 3.0], [4.0, 0.0, 1.0], [1.0, 0.0, 6.0], [2.0, 0.5, 2.0],
                         [1.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.3, 0.0, 0.3], [36.0, 0.0, 0.25]])
    n = means.shape[0]
    g = torch.Generator().manual_seed(7)
    feats = torch.randn(n, 3, generator=g)
    opac = torch.linspace(0.3, 1.0, n)
    inputs = [means, covs, feats, opac, torch.zeros(n, dtype=torch.int64)]
    for blend in ('alpha', 'sum'):
        emu, grads, cot = check_against_cpu(emulated, inputs, 1, 32, 48, blend)
        check_against_reference(inputs, emu, grads, cot, 1, 32, 48, blend)
        for i in (8, 9):  # entirely outside: no gradient at all
            assert not grads[0][i].any() and not grads[2][i].any() and grads[3][i] == 0


def test_emulated_cuda_footprints_starting_and_ending_on_tile_borders(emulated):
    # One opaque Gaussian per sample (sigma 2 px, radius 6), its mean swept in quarter pixels
    # along the diagonal so that its footprint's last row / column is the first of the second
    # tile (mean in (9.5, 10.5]) or its first row / column the second tile's first (mean in
    # [22.5, 23.5)); at those edge pixels alpha = exp(-4.5) > 1/255, so a tile rectangle one
    # tile short drops visible pixels.
    offsets = torch.arange(9.5, 23.75, 0.25)
    n = offsets.numel()
    means = torch.stack([offsets, offsets], 1)
    covs = torch.tensor([[4.0, 0.0, 4.0]]).repeat(n, 1)
    feats = torch.ones(n, 1)
    opac = torch.ones(n)
    inputs = [means, covs, feats, opac, torch.arange(n)]
    emu, _, _ = check_against_cpu(emulated, inputs, n, 32, 32, 'sum')
    # Every footprint pixel with alpha >= 1/255 is drawn: 13 x 13 pixels minus the corners.
    drawn = (emu[0][:, 0] > 0).sum(dim=(1, 2))
    ref, _ = reference_forward(*inputs, n, 32, 32, 'sum')
    assert torch.equal(drawn, (ref[:, 0] > 0).sum(dim=(1, 2)))


def test_emulated_cuda_early_termination_and_long_reverse_walk(emulated):
    # 600 Gaussians on one 16 x 16 tile: its list spans three shared batches of 256. Opaque
    # ones end most pixels' walks early (T < 1e-4), faint ones make other pixels composite
    # deep into the list, so the backward's reverse walk starts in different batches.
    g = torch.Generator().manual_seed(8)
    n = 600
    means = 2.0 + 12.0 * torch.rand(n, 2, generator=g)
    s = 0.5 + 1.5 * torch.rand(n, generator=g)
    covs = torch.stack([s, 0.1 * torch.rand(n, generator=g), s], 1)
    opac = torch.where(torch.arange(n) % 3 == 0, torch.full((n,), 0.97),
                       0.02 + 0.05 * torch.rand(n, generator=g))
    feats = torch.randn(n, 2, generator=g)
    inputs = [means, covs, feats, opac, torch.zeros(n, dtype=torch.int64)]
    emu, grads, cot = check_against_cpu(emulated, inputs, 1, 16, 16, 'alpha')
    final_t, n_contrib = emu[1], emu[2]
    assert (final_t >= 1e-4).all()
    stopped = final_t < 2e-3  # one more opaque Gaussian would have crossed 1e-4
    assert stopped.sum() > 20, 'no pixel terminated early'
    assert (n_contrib > 256).any(), 'no walk reached the second shared batch'
    ref_out, ref_t = reference_forward(*inputs, 1, 16, 16, 'alpha')
    torch.testing.assert_close(final_t, ref_t, rtol=1e-4, atol=1e-7)
    check_against_reference(inputs, emu, grads, cot, 1, 16, 16, 'alpha')
    # The sum blend has no stop: every pixel composites to the end of the list.
    check_against_cpu(emulated, inputs, 1, 16, 16, 'sum')


def test_emulated_cuda_results_do_not_depend_on_thread_schedule(emulated):
    # A missing barrier shows as stale shared data in one schedule or the other; correct
    # kernels give the same forward bits and the same gradients (up to atomics) in both.
    inputs = random_gaussians(300, 33, 20, 20, batch=1, dtype=torch.float32, seed=9,
                              var_range=(0.5, 30.0))
    results = []
    try:
        for order in (0, 1):
            emulated.set_schedule(order)
            fwd = emulated.rasterize_bev_gaussians_forward(*inputs, 1, 20, 20, 'alpha')
            cot = torch.linspace(-1, 1, fwd[0].numel()).view_as(fwd[0])
            grads = emulated.rasterize_bev_gaussians_backward(cot, *inputs, fwd[1], fwd[2], 1,
                                                              20, 20, 'alpha', None)
            results.append((fwd, grads))
    finally:
        emulated.set_schedule(0)
    (f0, g0), (f1, g1) = results
    for a, b in zip(f0[:3], f1[:3]):
        assert torch.equal(a, b)
    assert_grads_close(g1, g0, GRAD_RTOL[torch.float32])
    with pytest.raises(ValueError, match='order must be 0'):
        emulated.set_schedule(2)


def test_emulated_cuda_forward_is_bitwise_reproducible(emulated):
    inputs = random_gaussians(80, 20, 30, 30, batch=2, dtype=torch.float32, seed=10)
    a = emulated.rasterize_bev_gaussians_forward(*inputs, 2, 30, 30, 'alpha')
    b = emulated.rasterize_bev_gaussians_forward(*inputs, 2, 30, 30, 'alpha')
    for x, y in zip(a[:3], b[:3]):
        assert torch.equal(x, y)


# ------------------------------------------------------------------------------------------
# Race check: the emulation built with ThreadSanitizer, every CUDA thread a TSan fiber with
# happens-before only at barriers, warp operations and kernel boundaries.


def test_emulated_cuda_kernels_have_no_data_race_tsan():
    if cuda_emulation_build.compiler() is None:
        pytest.skip('no C++ compiler: the CUDA emulation cannot be built')
    # The control: a kernel that reads another thread's shared slot without a barrier.
    racy = cuda_emulation_build.run_tsan_driver('selftest-race')
    assert 'WARNING: ThreadSanitizer: data race' in racy.stderr, racy.stderr[-3000:]
    assert 'neighbour_kernel' in racy.stderr
    clean = cuda_emulation_build.run_tsan_driver('selftest-ok')
    assert clean.returncode == 0 and 'ThreadSanitizer' not in clean.stderr, clean.stderr[-3000:]
    # A barrier that one thread never reaches fails the launch with a description.
    divergent = cuda_emulation_build.run_tsan_driver('selftest-divergent')
    assert divergent.returncode == 0, divergent.stdout + divergent.stderr[-3000:]
    assert ('deadlock: 63 threads wait at a block barrier, 0 at a warp operation, 1 have '
            'exited') in divergent.stdout, divergent.stdout
    # The real kernels: binning, forward, backward, both blends, float and double.
    res = cuda_emulation_build.run_tsan_driver('kernels')
    assert res.returncode == 0 and 'ThreadSanitizer' not in res.stderr, res.stderr[-6000:]
    assert res.stdout.count('grads') == 3, res.stdout


# ------------------------------------------------------------------------------------------
# Findings in the CUDA sources (each test failed before its fix).


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_emulated_cuda_inf_grad_out_at_unreached_pixels_keeps_gradients_finite(emulated, blend):
    # Warp 0 of a tile is pixel rows 0-1. The Gaussian at (4.5, 0.5) (radius 2) reaches
    # columns 2-6 of those rows, not pixel (1, 15), where grad_out is Inf: that pixel must not
    # contribute (before the fix, its lane added 0 * Inf = NaN to the warp sum).
    means = torch.tensor([[4.5, 0.5], [24.0, 8.0]])
    covs = torch.tensor([[0.3, 0.0, 0.3], [2.0, 0.0, 2.0]])
    feats = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.2, 0.1]])
    opac = torch.tensor([0.8, 0.6])
    inputs = [means, covs, feats, opac, torch.zeros(2, dtype=torch.int64)]
    emu, cpu = forward_both(emulated, inputs, 1, 16, 32, blend)
    assert_forward_identical(emu, cpu)
    cot = torch.ones_like(emu[0])
    cot[0, :, 1, 15] = math.inf
    cot[0, 1, 15, 0] = -math.inf  # tile 0, warp 7: no Gaussian reaches it either
    ge, gc = backward_both(emulated, inputs, emu, cpu, cot, 1, 16, 32, blend)
    for g in gc:
        assert torch.isfinite(g).all()
    assert_grads_close(ge, gc, GRAD_RTOL[torch.float32])


# ------------------------------------------------------------------------------------------
# Hostile inputs and the value contract (docs/ops.md, "Input contract"), as on the CPU
# (tests/ops/test_rasterize_fuzz.py).


@pytest.mark.parametrize('dtype', [torch.float32, torch.float64], ids=['f32', 'f64'])
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_emulated_cuda_hostile_inputs_match_cpu_kernel(emulated, blend, dtype):
    # 2 x 64 small cases: degenerate / huge / tiny covariances, means far off the grid, on
    # pixel centres and edges, opacities 0 and 1, duplicates, empty samples. The CUDA
    # binning (tile rectangles clamped in double) must reach exactly the CPU kernel's pixels.
    gen = torch.Generator().manual_seed(7)
    for height, width in ((13, 20), (17, 5)):
        *inputs, condition = hostile_gaussians(gen, 64, height, width, 3, dtype)
        emu, cpu = forward_both(emulated, inputs, 64, height, width, blend)
        assert_forward_identical(emu, cpu)
        assert torch.isfinite(emu[0]).all() and (emu[2] > 0).sum() > 100
        cot = torch.randn(emu[0].shape, generator=gen, dtype=torch.float64).to(dtype)
        ge, gc = backward_both(emulated, inputs, emu, cpu, cot, 64, height, width, blend)
        for g in ge:
            assert torch.isfinite(g).all()
        # Mean / covariance / opacity gradients of ill-conditioned covariances are rounding
        # (the CUDA backward sums in T with atomics, the CPU kernel in double); below the
        # condition limit their relative error is still up to eps * condition, so the
        # tolerances are test_rasterize_fuzz.py's, not GRAD_RTOL.
        well = condition <= (1e3 if dtype == torch.float32 else 1e6)
        rtol = 1e-3 if dtype == torch.float32 else 1e-8
        assert_grads_close([g[well] for g in ge], [g[well] for g in gc], rtol)
        assert_grads_close(ge[2:3], gc[2:3], GRAD_RTOL[dtype], 'features')


def test_emulated_cuda_value_contract_errors_match_the_cpu_kernel(emulated):
    # The first offending Gaussian (lowest index, then batch id / means / covs / opacity) is
    # reported by both backends, with the same message; a later bad one is not.
    base = list(random_gaussians(12, 2, 8, 8, batch=2, dtype=torch.float32, seed=8))
    opacity = r'opacities must lie in \[0, 1\], got opacities\[6\] = '
    cases = [(0, 'means', (5, 1), math.nan, r'means must be finite, got means\[5\] = '
                                            r'\([-0-9.e+]+, nan\)'),
             (1, 'covs', (4, 2), -math.inf, r'covs must be finite, got covs\[4\] = '
                                            r'\([-0-9.e+]+, [-0-9.e+]+, -inf\)'),
             (3, 'opacities', 6, 1.5, opacity + '1.5'),
             (3, 'opacities', 6, math.nan, opacity + 'nan'),
             (3, 'opacities', 6, -1e-3, opacity + '-0.001')]
    for k, name, where, value, message in cases:
        inputs = [t.clone() for t in base]
        inputs[k][where] = value
        inputs[0][9, 0] = math.inf    # later bad Gaussians: not reported
        inputs[4][10] = 7
        for ops, backend in ((emulated, 'CUDA emulation'), (CPU, 'CPU')):
            with pytest.raises(ValueError, match=rf'forward \({backend}\): {message}'):
                ops.rasterize_bev_gaussians_forward(*inputs, 2, 8, 8, 'alpha')
    # A bad batch id before a bad value wins, as in the CPU kernel.
    inputs = [t.clone() for t in base]
    inputs[4][2], inputs[3][3] = -1, 2.0
    with pytest.raises(ValueError, match=r'batch_ids\[2\] = -1'):
        emulated.rasterize_bev_gaussians_forward(*inputs, 2, 8, 8, 'sum')
    # The backward rebuilds its binning from the inputs, so it checks them too.
    good = [t.clone() for t in base]
    out, final_t, n_contrib = emulated.rasterize_bev_gaussians_forward(*good, 2, 8, 8,
                                                                       'alpha')[:3]
    good[3][0] = 1.0 + 1e-6
    with pytest.raises(ValueError, match=r'backward \(CUDA emulation\): opacities must lie in'):
        emulated.rasterize_bev_gaussians_backward(torch.ones_like(out), *good, final_t,
                                                  n_contrib, 2, 8, 8, 'alpha', None)
    # Exactly 0 and 1 are valid.
    good[3][0], good[3][1] = 1.0, 0.0
    emulated.rasterize_bev_gaussians_forward(*good, 2, 8, 8, 'alpha')
