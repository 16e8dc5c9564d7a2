"""Fuzz tests of gaussianlss_ops.rasterize_bev_gaussians (CPU kernel) under hostile input,
against the PyTorch reference (ops/reference.py), and of the value contract (docs/ops.md,
"Input contract").

Thousands of small cases, from a fixed seed: every sample of an op call is one case (0 to 7
Gaussians from op_test_utils.hostile_gaussians: degenerate, huge and tiny covariances, means
far off the grid, on pixel centres and edges, opacities 0, 1, 0.99, duplicates, empty
samples) on a tiny grid, so a call runs 64 cases at once. For every blend and dtype:

- no crash; output, final_T and all four gradients finite;
- output and final_T equal to the reference; feature gradients for every Gaussian, mean /
  covariance / opacity gradients for the well-conditioned ones (covariance condition number
  <= 1e6 in float64, <= 1e3 in float32): the others' are rounding-dominated in any
  implementation (eps times the condition number is their relative error), so only their
  finiteness is asserted.

Tolerances are relative to the largest magnitude of each compared tensor: 1e-12 (float64) and
1e-5 (float32) for the forward, 1e-8 and 1e-3 for gradients (50 to 5000 times the largest
error seen on an AVX-512 machine). The reference runs in the kernel's dtype and takes the
same discrete decisions (it evaluates the same expressions in the same order); the remaining
differences are summation order and the last bit of exp, so the margins hold on any x86-64
CPU and any of the kernel's ISA variants (which give the same bits,
tests/ops/test_rasterize_cpu_paths.py). The inputs never put a decision exactly on a
threshold where only the last bit of exp could decide it (op_test_utils.hostile_gaussians).

Outside the contract: NaN / Inf in means or covs and opacities outside [0, 1] (NaN included)
are a ValueError naming the tensor, the Gaussian and its value (the first offending one);
NaN / Inf features propagate into exactly the pixels where that Gaussian is composited, as
in the reference; a non-finite grad_out propagates into the gradients (a loss scaler sees
the overflow) and nowhere else.
"""
from __future__ import annotations

import itertools
import math
import re

import pytest
import torch

from gaussianlss_ops import _extension
from gaussianlss_ops import rasterize_bev_gaussians, rasterize_bev_gaussians_with_state
from gaussianlss_ops.reference import (check_values, rasterize_bev_gaussians_reference,
                                       reference_forward)
from op_test_utils import hostile_gaussians

pytestmark = pytest.mark.skipif(not _extension.has_ops(),
                                reason='ops/_C*.so is not built (setup.py build_ext --inplace)')

SEED = 20250214
CALLS = 12             # op calls per (dtype, blend); 64 cases each
CASES_PER_CALL = 64
FWD_RTOL = {torch.float64: 1e-12, torch.float32: 1e-5}
GRAD_RTOL = {torch.float64: 1e-8, torch.float32: 1e-3}
MAX_CONDITION = {torch.float64: 1e6, torch.float32: 1e3}  # gradients compared below it
NAMES = ('means', 'covs', 'features', 'opacities')


def assert_close_to_scale(got, expected, rtol, what):
    """|got - expected| <= rtol * max |expected| (elementwise, one scale per tensor)."""
    assert got.shape == expected.shape and got.dtype == expected.dtype, what
    scale = max(expected.abs().max().item(), 1e-30) if expected.numel() else 1.0
    err = (got - expected).abs().max().item() if expected.numel() else 0.0
    assert err <= rtol * scale, f'{what}: max error {err:.3g}, scale {scale:.3g}'


def fuzz_calls(dtype, seed):
    """(inputs, condition, batch, height, width, generator) of every fuzz call: grids of 1 to 20
    rows and columns (one partial 16 x 16 tile, or two), 1 to 4 channels and 17 (the CPU
    kernel's vectorised channel blocks plus a tail)."""
    gen = torch.Generator().manual_seed(seed)
    for _ in range(CALLS):
        height, width = (int(v) for v in torch.randint(1, 21, (2,), generator=gen))
        channels = int(torch.tensor([1, 2, 3, 4, 17])[torch.randint(0, 5, (1,), generator=gen)])
        *inputs, condition = hostile_gaussians(gen, CASES_PER_CALL, height, width, channels,
                                               dtype)
        yield inputs, condition, CASES_PER_CALL, height, width, gen


@pytest.mark.parametrize('dtype', [torch.float64, torch.float32], ids=['f64', 'f32'])
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_fuzz_hostile_inputs_match_the_reference(dtype, blend):
    covered = composited = 0
    for inputs, condition, batch, height, width, gen in fuzz_calls(dtype, SEED):
        well = condition <= MAX_CONDITION[dtype]
        m, c, f, o, b = inputs
        leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
        out, final_t, n_contrib = rasterize_bev_gaussians_with_state(*leaves, b, batch, height,
                                                                     width, blend)
        ref_leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
        ref, ref_t = reference_forward(*ref_leaves, b, batch, height, width, blend)
        assert torch.isfinite(out).all() and torch.isfinite(final_t).all()
        assert_close_to_scale(out, ref.detach(), FWD_RTOL[dtype], 'out')
        assert_close_to_scale(final_t, ref_t, FWD_RTOL[dtype], 'final_T')
        # n_contrib is a position in the kernel's own tile lists; "none composited" compares
        # (a composited alpha >= 1/255 lowers T; a "sum" pixel gets a nonzero feature sum).
        reached = ref_t < 1 if blend == 'alpha' else (ref.detach() != 0).any(1)
        assert torch.equal(n_contrib > 0, reached)

        cot = torch.randn(out.shape, generator=gen, dtype=torch.float64).to(dtype)
        grads = torch.autograd.grad(out, leaves, cot)
        ref_grads = torch.autograd.grad(ref, ref_leaves, cot, allow_unused=True)
        for name, g, r, leaf in zip(NAMES, grads, ref_grads, ref_leaves):
            r = torch.zeros_like(leaf) if r is None else r
            assert torch.isfinite(g).all(), name
            rows = slice(None) if name == 'features' else well
            assert_close_to_scale(g[rows], r[rows], GRAD_RTOL[dtype], name)
        covered += int((n_contrib > 0).sum())
        composited += int((out != 0).any(1).sum())
    # The cases really draw something (not all off the grid or degenerate).
    assert covered > 1000 and composited > 1000, (covered, composited)


# ------------------------------------------------------------------------------------------
# The value contract: means and covs finite, opacities in [0, 1]


def _bad_value_cases(gen, count, dtype):
    """``count`` (inputs, tensor name, index, message regex) with one value outside the
    contract (plus, sometimes, another one at a higher index that must not be reported)."""
    bad_values = {'means': [math.nan, math.inf, -math.inf],
                  'covs': [math.nan, math.inf, -math.inf],
                  'opacities': [math.nan, math.inf, -math.inf, -1e-6, 1.0 + 1e-6, -1.0, 2.0,
                                1e30]}
    for k in range(count):
        *inputs, _ = hostile_gaussians(gen, 4, 8, 8, 2, dtype)
        while inputs[0].shape[0] < 2:
            *inputs, _ = hostile_gaussians(gen, 4, 8, 8, 2, dtype)
        n = inputs[0].shape[0]
        name = ('means', 'covs', 'opacities')[k % 3]
        t = inputs[NAMES.index(name)]
        i = int(torch.randint(0, n, (1,), generator=gen))
        values = bad_values[name]
        v = values[int(torch.randint(0, len(values), (1,), generator=gen))]
        if t.dim() == 2:
            t[i, int(torch.randint(0, t.shape[1], (1,), generator=gen))] = v
        else:
            t[i] = v
        if i + 1 < n:  # a later bad Gaussian is not the one reported
            inputs[3][n - 1] = 5.0
        yield inputs, name, i


@pytest.mark.parametrize('dtype', [torch.float64, torch.float32], ids=['f64', 'f32'])
def test_values_outside_the_contract_raise_naming_the_tensor(dtype):
    gen = torch.Generator().manual_seed(SEED + 1)
    must = {'means': 'must be finite', 'covs': 'must be finite',
            'opacities': r'must lie in \[0, 1\]'}
    for inputs, name, i in _bad_value_cases(gen, 150, dtype):
        pattern = rf'{name} {must[name]}, got {name}\[{i}\] = '
        # Forward through the public API, the raw op (so the backward op too), the reference.
        leaves = [t.clone().requires_grad_() for t in inputs[:4]]
        with pytest.raises(ValueError, match=r'forward \(CPU\): ' + pattern):
            rasterize_bev_gaussians(*leaves, inputs[4], 4, 8, 8)
        with pytest.raises(ValueError, match=r'rasterize_bev_gaussians_reference: ' + pattern):
            rasterize_bev_gaussians_reference(*inputs, 4, 8, 8)
    # The value is printed as Python prints it.
    m, c, f, o, b = _two_gaussians(dtype)
    o[0], m[1, 1] = 1.5, math.nan
    with pytest.raises(ValueError, match=re.escape('opacities[0] = 1.5')):
        rasterize_bev_gaussians(m, c, f, o, b, 2, 8, 8)
    o[0] = 1.0
    with pytest.raises(ValueError, match=re.escape('means must be finite, got means[1] = (')
                       + r'[-0-9.e+]+, nan\)'):
        rasterize_bev_gaussians(m, c, f, o, b, 2, 8, 8)


def _two_gaussians(dtype):
    m = torch.tensor([[2.5, 3.0], [5.0, 4.5]], dtype=dtype)
    c = torch.tensor([[1.0, 0.2, 2.0], [3.0, -0.5, 1.0]], dtype=dtype)
    return m, c, torch.ones(2, 3, dtype=dtype), torch.tensor([0.5, 1.0], dtype=dtype), \
        torch.tensor([0, 1])


def test_backward_op_checks_the_values_too():
    m, c, f, o, b = _two_gaussians(torch.float64)
    op = torch.ops.gaussian_lss
    out, final_t, n_contrib, offsets, ids, rows = op.rasterize_bev_gaussians_forward(
        m, c, f, o, b, 2, 8, 8, 'alpha')
    c[1, 2] = math.inf
    # Preparing again, or walking the forward's lists (with or without its row spans).
    for lists in ((), (offsets, ids), (offsets, ids, rows)):
        with pytest.raises(ValueError, match=r'backward \(CPU\): covs must be finite, '
                                             r'got covs\[1\] = \(3, -0.5, inf\)'):
            op.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 2, 8, 8,
                                                'alpha', *lists)


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_opacities_exactly_zero_and_one_are_valid(blend):
    # Sigmoid opacities under bfloat16 autocast round to exactly 1.0 (and can underflow to 0).
    m, c, f, _, b, _ = hostile_gaussians(torch.Generator().manual_seed(2), 8, 12, 12, 3,
                                         torch.float32)
    o = torch.where(torch.arange(len(f)) % 2 == 0, 1.0, 0.0)
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out = rasterize_bev_gaussians(*leaves, b, 8, 12, 12, blend)
    torch.testing.assert_close(out, rasterize_bev_gaussians_reference(m, c, f, o, b, 8, 12, 12,
                                                                      blend))
    assert all(torch.isfinite(g).all() for g in torch.autograd.grad(out.sum(), leaves))
    check_values(m, c, o, b, 8)  # the reference's checks accept them too


# ------------------------------------------------------------------------------------------
# Non-finite features and grad_out propagate


@pytest.mark.parametrize('dtype', [torch.float64, torch.float32], ids=['f64', 'f32'])
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_non_finite_features_propagate_like_the_reference(dtype, blend):
    gen = torch.Generator().manual_seed(SEED + 2)
    for inputs, _, batch, height, width, _ in itertools.islice(fuzz_calls(dtype, SEED + 3), 4):
        m, c, f, o, b = inputs
        f = f.clone()
        hit = torch.rand(f.shape, generator=gen) < 0.1
        f[hit] = torch.tensor([math.nan, math.inf, -math.inf], dtype=dtype)[
            torch.randint(0, 3, (int(hit.sum()),), generator=gen)]
        leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
        out = rasterize_bev_gaussians(*leaves, b, batch, height, width, blend)
        ref_leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
        ref = rasterize_bev_gaussians_reference(*ref_leaves, b, batch, height, width, blend)
        # Same NaN / +-Inf pattern, the finite values equal.
        assert torch.equal(torch.isnan(out), torch.isnan(ref))
        assert torch.equal(torch.isinf(out), torch.isinf(ref))
        assert torch.equal(out[torch.isinf(out)], ref[torch.isinf(ref)].detach())
        finite = torch.isfinite(ref)
        assert_close_to_scale(out[finite], ref.detach()[finite], FWD_RTOL[dtype], 'out')
        assert (~torch.isfinite(out)).any()  # the case really propagates something
        # dL/df = sum of w g_out does not involve the features: finite and equal.
        cot = torch.randn(out.shape, generator=gen, dtype=torch.float64).to(dtype)
        g_f = torch.autograd.grad(out, leaves[2], cot)[0]
        r_f = torch.autograd.grad(ref, ref_leaves[2], cot)[0]
        assert torch.isfinite(g_f).all()
        assert_close_to_scale(g_f, r_f, GRAD_RTOL[dtype], 'features')


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_non_finite_grad_out_propagates_to_the_gaussians_it_reaches(blend):
    # AMP loss scaling relies on an overflowed gradient reaching the parameters' gradients.
    m = torch.tensor([[3.5, 3.5], [12.5, 12.5]], dtype=torch.float64)
    c = torch.tensor([[1.0, 0.0, 1.0]] * 2, dtype=torch.float64)
    f = torch.ones(2, 2, dtype=torch.float64)
    o = torch.tensor([0.5, 0.5], dtype=torch.float64)
    b = torch.zeros(2, dtype=torch.int64)
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out = rasterize_bev_gaussians(*leaves, b, 1, 16, 16, blend)
    cot = torch.zeros_like(out)
    cot[0, 0, 3, 3] = math.inf
    grads = torch.autograd.grad(out, leaves, cot)
    assert all(not torch.isfinite(g[0]).all() for g in grads)   # reaches pixel (3, 3)
    assert all(torch.isfinite(g[1]).all() for g in grads)       # does not
