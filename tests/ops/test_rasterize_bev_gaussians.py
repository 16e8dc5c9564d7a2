"""Tests of gaussianlss_ops.rasterize_bev_gaussians: kernels against the PyTorch reference (the
oracle), the compositing rules (order, ties, T < 1e-4 stop, invalid Gaussians), gradients (reference
comparison with random cotangents, float64 gradcheck), registration and bad input.

CUDA variants run only where torch.cuda.is_available() (the suite's conftest skips items
marked ``cuda``); they compare CUDA against the CPU kernel.
"""
from __future__ import annotations

import math

import pytest
import torch
from torch._subclasses.fake_tensor import FakeTensorMode
from torch.fx.experimental.symbolic_shapes import ShapeEnv

import gaussianlss_ops
from gaussianlss_ops import _extension
from gaussianlss_ops import rasterize_bev_gaussians, rasterize_bev_gaussians_with_state
from gaussianlss_ops.reference import rasterize_bev_gaussians_reference, reference_forward
from op_test_utils import assert_same_bits_across_thread_counts

pytestmark = pytest.mark.skipif(not _extension.has_ops(),
                                reason='ops/_C*.so is not built (setup.py build_ext --inplace)')

DEVICES = ['cpu', pytest.param('cuda', marks=pytest.mark.cuda)]
OP = torch.ops.gaussian_lss


def random_gaussians(n: int, channels: int, height: int, width: int, batch: int = 1,
                     dtype=torch.float64, seed: int = 0, var_range=(0.3, 6.0)):
    """Random Gaussians over (and slightly beyond) the grid; a few opacities are exactly 1."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 2, generator=g, dtype=dtype) * torch.tensor(
        [width + 6.0, height + 6.0], dtype=dtype) - 3.0
    lo, hi = var_range
    a = lo + (hi - lo) * torch.rand(n, generator=g, dtype=dtype)
    b = lo + (hi - lo) * torch.rand(n, generator=g, dtype=dtype)
    th = math.pi * torch.rand(n, generator=g, dtype=dtype)
    c, s = torch.cos(th), torch.sin(th)
    covs = torch.stack([a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c], 1)
    feats = torch.randn(n, channels, generator=g, dtype=dtype)
    opac = 0.05 + 0.95 * torch.rand(n, generator=g, dtype=dtype)
    opac[::7] = 1.0
    bids = torch.randint(0, batch, (n,), generator=g)
    return means, covs, feats, opac, bids


def to(device, *tensors):
    return [t.to(device) for t in tensors]


# ------------------------------------------------------------------------------------------
# Loading and registration


def test_missing_extension_error_names_the_build_command(monkeypatch):
    cause = ImportError('libfoo.so: cannot open shared object file')
    monkeypatch.setattr(_extension, '_loaded', False)
    monkeypatch.setattr(_extension, '_error', cause)
    m, c, f, o, b = random_gaussians(3, 2, 8, 8)
    with pytest.raises(RuntimeError, match=r'pip install --no-build-isolation -e \.') as info:
        rasterize_bev_gaussians(m, c, f, o, b, 1, 8, 8)
    assert 'libfoo.so' in str(info.value) and info.value.__cause__ is cause
    assert not _extension.has_cuda_kernels()


def test_schema_and_registration():
    fwd = OP.rasterize_bev_gaussians_forward.default._schema
    bwd = OP.rasterize_bev_gaussians_backward.default._schema
    assert [a.name for a in fwd.arguments] == [
        'means', 'covs', 'features', 'opacities', 'batch_ids', 'batch_size', 'height', 'width',
        'blend']
    assert [r.name for r in fwd.returns] == [
        'out', 'final_T', 'n_contrib', 'tile_offsets', 'flatten_ids', 'row_spans']
    assert [a.name for a in bwd.arguments][-4:] == [
        'blend', 'tile_offsets', 'flatten_ids', 'row_spans']
    assert [r.name for r in bwd.returns] == [
        'grad_means', 'grad_covs', 'grad_features', 'grad_opacities']
    for name in ('rasterize_bev_gaussians_forward', 'rasterize_bev_gaussians_backward'):
        for key in ('CPU', 'Autograd'):
            assert torch._C._dispatch_has_kernel_for_dispatch_key(f'gaussian_lss::{name}', key)
    assert gaussianlss_ops.has_ops()
    assert gaussianlss_ops.has_cuda_kernels() == torch._C._dispatch_has_kernel_for_dispatch_key(
        'gaussian_lss::rasterize_bev_gaussians_forward', 'CUDA')


@pytest.mark.parametrize('device', DEVICES)
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_opcheck(blend, device):
    # torch 2.1.2's optests need `expecttest` (in requirements/stack.in). Schema and autograd
    # registration pass. The forward's flatten_ids has a data-dependent length, and torch 2.1
    # handles such an output only where a shape environment allows it: the fake-tensor and
    # static AOT checks (a fake mode without one) get DynamicOutputShapeException, as for any
    # op of data-dependent output shape (torch.nonzero), and the dynamic AOT check stops in
    # the min-cut partitioner, which asks every saved tensor for a size hint
    # (GuardOnDataDependentSymNode). Fake tensors with a shape environment are checked in
    # test_meta_kernels_give_shapes_without_data, torch.compile in the test after it.
    optests = pytest.importorskip('torch.testing._internal.optests')
    from torch._subclasses.fake_tensor import DynamicOutputShapeException
    from torch.fx.experimental.symbolic_shapes import GuardOnDataDependentSymNode
    m, c, f, o, b = to(device, *random_gaussians(20, 3, 16, 16, batch=2))
    args = ([t.requires_grad_() for t in (m, c, f, o)] + [b, 2, 16, 12, blend])
    result = optests.opcheck(OP.rasterize_bev_gaussians_forward.default, args,
                             test_utils=tuple(optests.generate_tests.ALL_TEST_UTILS),
                             raise_exception=False)
    assert set(result) == set(optests.generate_tests.ALL_TEST_UTILS)
    assert result['test_schema'] == 'SUCCESS', result
    assert result['test_autograd_registration'] == 'SUCCESS', result
    for name in ('test_faketensor', 'test_aot_dispatch_static'):
        assert isinstance(result[name], DynamicOutputShapeException), result
    assert isinstance(result['test_aot_dispatch_dynamic'], GuardOnDataDependentSymNode), result


def test_meta_kernels_give_shapes_without_data():
    # The backward's Meta kernel is C++; the forward's abstract implementation is Python's
    # (gaussianlss_ops._meta: flatten_ids has a data-dependent length E).
    assert torch._C._dispatch_has_kernel_for_dispatch_key(
        'gaussian_lss::rasterize_bev_gaussians_backward', 'Meta')
    m, c, f, o, b = random_gaussians(7, 5, 4, 4, dtype=torch.float32)
    fake_mode = FakeTensorMode(shape_env=ShapeEnv())
    with fake_mode:
        m, c, f, o, b = (fake_mode.from_tensor(t) for t in (m, c, f, o, b))
        out, final_t, n_contrib, offsets, ids, rows = OP.rasterize_bev_gaussians_forward(
            m, c, f, o, b, 3, 9, 35, 'sum')
        assert out.shape == (3, 5, 9, 35) and out.dtype == f.dtype
        assert final_t.shape == (3, 9, 35) and n_contrib.shape == (3, 9, 35)
        assert n_contrib.dtype == offsets.dtype == ids.dtype == rows.dtype == torch.int32
        assert offsets.shape == (3, 1, 3)  # (B, ceil(H / 16), ceil(W / 16)): static
        for t in (ids, rows):  # E and 3 N + 2 R: unbacked
            assert t.dim() == 1 and isinstance(t.shape[0], torch.SymInt)
        grads = OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 3,
                                                    9, 35, 'sum', offsets, ids, rows)
        assert [tuple(g.shape) for g in grads] == [(7, 2), (7, 3), (7, 5), (7,)]
    # On plain meta tensors (no shape environment) E has no symbol: a placeholder 0.
    m, c, f, o, b = (t.to('meta') for t in random_gaussians(7, 5, 4, 4, dtype=torch.float32))
    out, final_t, n_contrib, offsets, ids, rows = OP.rasterize_bev_gaussians_forward(
        m, c, f, o, b, 3, 9, 11, 'sum')
    assert out.device.type == 'meta' and out.shape == (3, 5, 9, 11)
    assert offsets.shape == (3, 1, 1) and ids.shape == (0,) and rows.shape == (0,)
    grads = OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 3, 9, 11,
                                                'sum', offsets, ids, rows)
    assert [tuple(g.shape) for g in grads] == [(7, 2), (7, 3), (7, 5), (7,)]
    # The kernels' own checks and messages (rasterize_bev_gaussians_checks.h; the forward's
    # abstract implementation makes the same ones).
    with pytest.raises(ValueError, match=r'\(Meta\): blend must be "alpha" or "sum"'):
        OP.rasterize_bev_gaussians_forward(m, c, f, o, b, 3, 9, 11, 'max')
    with pytest.raises(TypeError, match=r'\(Meta\): batch_ids must be int64, got torch.int32'):
        OP.rasterize_bev_gaussians_forward(m, c, f, o, b.int(), 3, 9, 11, 'sum')
    with pytest.raises(ValueError, match=r'\(Meta\): covs must have shape \(7, 3\).*got \(7, 2\)'):
        OP.rasterize_bev_gaussians_forward(m, c[:, :2], f, o, b, 3, 9, 11, 'sum')
    with pytest.raises(ValueError, match=r'\(Meta\): grad_out must have shape \(3, 5, 9, 11\)'):
        OP.rasterize_bev_gaussians_backward(out[:, :2], m, c, f, o, b, final_t, n_contrib, 3, 9,
                                            11, 'sum')
    with pytest.raises(ValueError, match=r'\(Meta\): tile_offsets must have shape .*\(3, 1, 1\), '
                                         r'got \(3, 2, 1\)'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 3, 9, 11,
                                            'sum', offsets.new_empty(3, 2, 1), ids)
    with pytest.raises(ValueError, match=r'given together'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 3, 9, 11,
                                            'sum', offsets)
    with pytest.raises(TypeError, match=r'\(Meta\): row_spans must be int32, got torch.int64'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 3, 9, 11,
                                            'sum', offsets, ids, rows.long())


def test_torch_compile_runs_the_op_between_graphs():
    # aot_eager: Dynamo + AOT autograd through the abstract implementation and the Autograd
    # kernel, no code generation. The forward's flatten_ids has a data-dependent length, so
    # under Dynamo's default (capture_dynamic_output_shape_ops off) the op is a graph break
    # ("dynamic shape operator"): it runs eagerly, its autograd graph included, and the code
    # around it is compiled. Values and gradients are those of eager mode; fullgraph=True is
    # refused with that reason.
    m, c, f, o, b = random_gaussians(40, 4, 16, 16, dtype=torch.float32)

    def loss(m, c, f, o):
        return (rasterize_bev_gaussians(m, c, f, o, b, 1, 16, 16) ** 2).sum()

    torch._dynamo.reset()
    compiled = torch.compile(loss, backend='aot_eager')
    eager_in = [t.clone().requires_grad_() for t in (m, c, f, o)]
    comp_in = [t.clone().requires_grad_() for t in (m, c, f, o)]
    expected = loss(*eager_in)
    got = compiled(*comp_in)
    torch.testing.assert_close(got, expected)
    for a, e in zip(torch.autograd.grad(got, comp_in), torch.autograd.grad(expected, eager_in)):
        torch.testing.assert_close(a, e)
    torch._dynamo.reset()
    with pytest.raises(torch._dynamo.exc.Unsupported, match='dynamic shape operator'):
        torch.compile(loss, backend='aot_eager', fullgraph=True)(*comp_in)
    torch._dynamo.reset()


def test_autograd_outputs_and_double_backward_rejected():
    m, c, f, o, b = random_gaussians(30, 4, 16, 16)
    leaves = [t.requires_grad_() for t in (m, c, f, o)]
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(*leaves, b, 1, 16, 16)
    assert out.requires_grad and not final_t.requires_grad and not n_contrib.requires_grad
    assert n_contrib.dtype == torch.int32 and final_t.dtype == out.dtype
    grads = torch.autograd.grad((out ** 2).sum(), leaves, create_graph=True)
    with pytest.raises(RuntimeError, match='double backward'):
        torch.autograd.grad(grads[2].sum(), leaves[2])


@pytest.mark.parametrize('low', [torch.bfloat16, torch.float16], ids=['bf16', 'f16'])
def test_autocast_runs_the_op_in_float32(low):
    # Under autocast, matmuls / convs hand the op low-precision tensors next to float32 ones;
    # the Autocast kernel casts them up (differentiably), runs in float32, returns float32.
    # (torch 2.1's CPU autocast runs in bfloat16 only; float16 inputs are cast up there too.)
    for key in ('AutocastCPU', 'AutocastCUDA'):
        assert torch._C._dispatch_has_kernel_for_dispatch_key(
            'gaussian_lss::rasterize_bev_gaussians_forward', key)
    m, c, f, o, b = random_gaussians(40, 4, 16, 16, dtype=torch.float32, seed=9)
    o[:5] = 1.0  # a bfloat16 sigmoid rounds to exactly 1.0: valid
    f_low = f.to(low).requires_grad_()
    m_leaf = m.clone().requires_grad_()
    with torch.autocast('cpu', dtype=torch.bfloat16):
        out = rasterize_bev_gaussians(m_leaf, c, f_low, o, b, 1, 16, 16)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, rasterize_bev_gaussians(m, c, f_low.float().detach(), o, b,
                                                            1, 16, 16), rtol=0, atol=0)
    g_f, g_m = torch.autograd.grad(out.square().sum(), (f_low, m_leaf))
    assert g_f.dtype == low and g_m.dtype == torch.float32
    assert torch.isfinite(g_f.float()).all() and g_f.float().abs().sum() > 0
    # float64 is left alone (autocast never casts it); a float64 / low mix stays an error.
    md, cd, fd, od = (t.double() for t in (m, c, f, o))
    with torch.autocast('cpu', dtype=torch.bfloat16):
        assert rasterize_bev_gaussians(md, cd, fd, od, b, 1, 16, 16).dtype == torch.float64
        with pytest.raises(TypeError, match='must have the dtype of features'):
            rasterize_bev_gaussians(md, cd, fd.to(low), od, b, 1, 16, 16)


# ------------------------------------------------------------------------------------------
# Forward against the reference

FORWARD_CASES = [(1, 50, 50, 300), (3, 37, 61, 200), (64, 100, 100, 500), (128, 200, 200, 400),
                 (256, 50, 80, 150)]


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
@pytest.mark.parametrize('channels,height,width,n', FORWARD_CASES)
def test_forward_matches_reference_float64(channels, height, width, n, blend):
    m, c, f, o, b = random_gaussians(n, channels, height, width, batch=2,
                                     seed=channels + height)
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(m, c, f, o, b, 2, height,
                                                                 width, blend)
    ref, ref_t = reference_forward(m, c, f, o, b, 2, height, width, blend)
    assert out.shape == (2, channels, height, width) and out.dtype == torch.float64
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(final_t, ref_t, rtol=1e-10, atol=1e-12)
    assert (ref.abs().sum(1) > 0).float().mean() > 0.3  # the case really covers the grid
    assert ((n_contrib > 0) == (ref.abs().sum(1) > 0)).all()


@pytest.mark.parametrize('device', DEVICES)
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_forward_float32(device, blend):
    m, c, f, o, b = to(device, *random_gaussians(400, 32, 64, 48, batch=2, dtype=torch.float32,
                                                 seed=3))
    out = rasterize_bev_gaussians(m, c, f, o, b, 2, 64, 48, blend)
    ref = rasterize_bev_gaussians_reference(*(t.double() for t in (m, c, f, o)), b, 2, 64, 48,
                                            blend)
    assert out.dtype == torch.float32 and out.device.type == device
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize('device', DEVICES)
def test_empty_samples_and_empty_input(device):
    m, c, f, o, b = to(device, *random_gaussians(120, 5, 20, 24, batch=2, seed=4))
    b = b * 2  # samples 0 and 2 only; 1 and 3 empty
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(m, c, f, o, b, 4, 20, 24)
    for s in (1, 3):
        assert (out[s] == 0).all() and (final_t[s] == 1).all() and (n_contrib[s] == 0).all()
    torch.testing.assert_close(out, rasterize_bev_gaussians_reference(m, c, f, o, b, 4, 20, 24))

    leaves = [t[:0].clone().requires_grad_() for t in (m, c, f, o)]
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(*leaves, b[:0], 3, 10, 12)
    assert out.shape == (3, 5, 10, 12) and (out == 0).all()
    assert (final_t == 1).all() and (n_contrib == 0).all()
    grads = torch.autograd.grad(out.sum(), leaves)
    assert [tuple(g.shape) for g in grads] == [(0, 2), (0, 3), (0, 5), (0,)]


# ------------------------------------------------------------------------------------------
# Compositing rules, checked by hand


def _stack(n, dtype=torch.float64):
    """n round Gaussians centred on the centre of pixel (2, 3) of a 6 x 8 grid (g = 1 there)."""
    means = torch.tensor([[3.5, 2.5]], dtype=dtype).repeat(n, 1)
    covs = torch.tensor([[0.5, 0.0, 0.5]], dtype=dtype).repeat(n, 1)
    feats = torch.eye(n, dtype=dtype)
    return means, covs, feats, torch.zeros(n, dtype=torch.int64)


@pytest.mark.parametrize('device', DEVICES)
def test_order_descending_opacity_ties_by_index(device):
    m, c, f, b = to(device, *_stack(3))
    o = torch.tensor([0.5, 0.7, 0.5], dtype=torch.float64, device=device)
    out = rasterize_bev_gaussians(m, c, f, o, b, 1, 6, 8)[0, :, 2, 3]
    # Order: 1 (o = 0.7), then the tie 0 before 2.
    expect = torch.tensor([0.5 * 0.3, 0.7, 0.5 * 0.3 * 0.5], dtype=torch.float64)
    torch.testing.assert_close(out.cpu(), expect, rtol=1e-12, atol=1e-12)
    out_sum = rasterize_bev_gaussians(m, c, f, o, b, 1, 6, 8, 'sum')[0, :, 2, 3]
    torch.testing.assert_close(out_sum.cpu(), o.cpu(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(rasterize_bev_gaussians(m, c, f, o, b, 1, 6, 8),
                               rasterize_bev_gaussians_reference(m, c, f, o, b, 1, 6, 8))


@pytest.mark.parametrize('device', DEVICES)
def test_transmittance_stop(device):
    m, c, f, b = to(device, *_stack(4))
    o = torch.tensor([0.98, 0.98, 0.98, 0.5], dtype=torch.float64, device=device)
    out, final_t, n_contrib = rasterize_bev_gaussians_with_state(m, c, f, o, b, 1, 6, 8)
    # T: 1 -> 0.02 -> 4e-4; the third would leave 8e-6 < 1e-4, so it and everything after
    # it (the fourth would still leave 2e-4) are dropped.
    t1 = 1 - 0.98
    expect = torch.tensor([0.98, 0.98 * t1, 0.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(out[0, :, 2, 3].cpu(), expect, rtol=1e-12, atol=1e-12)
    assert abs(final_t[0, 2, 3].item() - t1 * t1) < 1e-15
    if device == 'cpu':
        assert n_contrib[0, 2, 3].item() == 2  # CPU: 1 + list position of the last composited
    # Gradients with the stop in place agree with the reference.
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    cot = torch.randn(1, 4, 6, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    cot = cot.to(device)
    g1 = torch.autograd.grad(rasterize_bev_gaussians(*leaves, b, 1, 6, 8), leaves, cot)
    g2 = torch.autograd.grad(rasterize_bev_gaussians_reference(*leaves, b, 1, 6, 8), leaves, cot)
    for a, r in zip(g1, g2):
        torch.testing.assert_close(a, r, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize('device', DEVICES)
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_invalid_gaussians_contribute_nothing(device, blend):
    m, c, f, o, b = random_gaussians(60, 4, 16, 20, seed=5)
    bad_m = torch.tensor([[5.0, 5.0]] * 6, dtype=torch.float64)
    bad_c = torch.tensor([[2.0, 0.0, 2.0]] * 6, dtype=torch.float64)
    bad_o = torch.full((6,), 0.8, dtype=torch.float64)
    bad_c[0] = torch.tensor([1.0, 2.0, 1.0])            # det < 0
    bad_c[1] = torch.tensor([-1.0, 0.0, 2.0])           # s_xx < 0
    bad_c[2] = torch.tensor([1.0, 1.0, 1.0])            # det = 0
    # Positive definite, but not in float64: det overflows, a conic entry overflows.
    bad_c[3] = torch.tensor([1e200, 0.0, 1e200], dtype=torch.float64)
    bad_c[4] = torch.tensor([1.0, 0.0, 1e-310], dtype=torch.float64)
    bad_o[5] = 0.0                                       # opacity 0 (valid, draws nothing)
    # NaN / Inf means and covs are errors (test_rasterize_fuzz.py).
    bad_f = torch.randn(6, 4, dtype=torch.float64)
    mm, cc, ff = torch.cat([bad_m, m]), torch.cat([bad_c, c]), torch.cat([bad_f, f])
    oo, bb = torch.cat([bad_o, o]), torch.cat([torch.zeros(6, dtype=torch.int64), b])
    leaves = [t.to(device).requires_grad_() for t in (mm, cc, ff, oo)]
    out = rasterize_bev_gaussians(*leaves, bb.to(device), 1, 16, 20, blend)
    clean = rasterize_bev_gaussians(*to(device, m, c, f, o, b), 1, 16, 20, blend)
    torch.testing.assert_close(out, clean, rtol=1e-12, atol=1e-12)
    grads = torch.autograd.grad((out * torch.randn_like(out)).sum(), leaves)
    for g in grads:
        assert torch.isfinite(g).all() and (g[:6] == 0).all()


# ------------------------------------------------------------------------------------------
# Backward


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
@pytest.mark.parametrize('channels,height,width', [(1, 24, 24), (16, 40, 56), (128, 64, 64)])
def test_backward_matches_reference(channels, height, width, blend):
    m, c, f, o, b = random_gaussians(250, channels, height, width, batch=2, seed=channels)
    leaves = [t.requires_grad_() for t in (m, c, f, o)]
    cot = torch.randn(2, channels, height, width, dtype=torch.float64,
                      generator=torch.Generator().manual_seed(1))
    g1 = torch.autograd.grad(rasterize_bev_gaussians(*leaves, b, 2, height, width, blend),
                             leaves, cot)
    g2 = torch.autograd.grad(
        rasterize_bev_gaussians_reference(*leaves, b, 2, height, width, blend), leaves, cot)
    for name, a, r in zip(('means', 'covs', 'features', 'opacities'), g1, g2):
        assert a.abs().max() > 0, name
        torch.testing.assert_close(a, r, rtol=1e-8, atol=1e-9, msg=lambda s: f'{name}: {s}')


def test_backward_float32_noncontiguous_and_expanded_grad():
    m, c, f, o, b = random_gaussians(200, 8, 32, 40, dtype=torch.float32, seed=6)
    # Non-contiguous inputs: strided views and a transposed copy.
    m_nc = torch.stack([m, m], 2)[:, :, 0]
    f_nc = f.t().contiguous().t()
    o_nc = torch.stack([o, o], 1)[:, 0]
    assert not (m_nc.is_contiguous() or f_nc.is_contiguous() or o_nc.is_contiguous())
    leaves = [t.clone().requires_grad_() for t in (m_nc, c, f_nc, o_nc)]
    rasterize_bev_gaussians(*leaves, b, 1, 32, 40).sum().backward()  # expanded grad_out
    ref_leaves = [t.detach().double().requires_grad_() for t in (m, c, f, o)]
    rasterize_bev_gaussians_reference(*ref_leaves, b, 1, 32, 40).sum().backward()
    for a, r in zip(leaves, ref_leaves):
        torch.testing.assert_close(a.grad.double(), r.grad, rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_float32_wide_channels_and_partial_tiles(blend):
    # C = 37: two full 16-channel blocks of the CPU kernel's in-register tile transposes and
    # a 5-channel tail; 40 columns: full 16-pixel tiles and a partial one; a contiguous
    # grad_out, so the backward takes its vectorised gather and dot product.
    m, c, f, o, b = random_gaussians(300, 37, 36, 40, dtype=torch.float32, seed=11)
    leaves = [t.clone().requires_grad_() for t in (m, c, f, o)]
    out = rasterize_bev_gaussians(*leaves, b, 1, 36, 40, blend)
    ref_leaves = [t.detach().double().requires_grad_() for t in (m, c, f, o)]
    ref = rasterize_bev_gaussians_reference(*ref_leaves, b, 1, 36, 40, blend)
    torch.testing.assert_close(out.double(), ref, rtol=1e-5, atol=1e-5)
    g = torch.randn(out.shape, generator=torch.Generator().manual_seed(12))
    out.backward(g)
    ref.backward(g.double())
    for a, r in zip(leaves, ref_leaves):
        torch.testing.assert_close(a.grad.double(), r.grad, rtol=2e-4, atol=2e-4)


def test_deterministic_across_thread_counts():
    m, c, f, o, b = random_gaussians(400, 32, 48, 48, batch=2, dtype=torch.float32, seed=7)
    cot = torch.randn(2, 32, 48, 48, generator=torch.Generator().manual_seed(2))
    assert_same_bits_across_thread_counts(m, c, f, o, b, 2, 48, 48, cot,
                                          (1, max(2, torch.get_num_threads())))


def _gradcheck_inputs(device):
    # Six Gaussians on a 10 x 12 grid, opacities away from the clamp except one that is
    # clamped on a patch around its centre; random placement keeps every pixel away from the
    # footprint, 1/255 and stop decision boundaries (a measure-zero set).
    m, c, f, o, b = random_gaussians(6, 2, 10, 12, seed=11, var_range=(0.5, 3.0))
    m = m.clamp(1.0, 9.0)
    # 0.9995, not 1: gradcheck's finite differences step o by 1e-6 and must stay in [0, 1].
    o = torch.tensor([0.3, 0.45, 0.6, 0.75, 0.9, 0.9995], dtype=torch.float64)
    return [t.to(device).requires_grad_(i < 4) for i, t in enumerate((m, c, f, o, b))]


@pytest.mark.parametrize('device', DEVICES)
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
def test_gradcheck(device, blend):
    m, c, f, o, b = _gradcheck_inputs(device)
    fn = lambda m_, c_, f_, o_: rasterize_bev_gaussians(m_, c_, f_, o_, b, 1, 10, 12, blend)  # noqa
    assert torch.autograd.gradcheck(fn, (m, c, f, o), eps=1e-6, atol=1e-6, rtol=1e-5,
                                    nondet_tol=1e-12 if device == 'cuda' else 0.0)


# ------------------------------------------------------------------------------------------
# CUDA against CPU


@pytest.mark.cuda
@pytest.mark.parametrize('blend', ['alpha', 'sum'])
@pytest.mark.parametrize('channels,height,width', [(1, 50, 50), (64, 100, 100), (128, 200, 200),
                                                   (3, 37, 61)])
def test_cuda_matches_cpu(channels, height, width, blend):
    m, c, f, o, b = random_gaussians(800, channels, height, width, batch=2,
                                     dtype=torch.float32, seed=channels + 1)
    cot = torch.randn(2, channels, height, width, generator=torch.Generator().manual_seed(3))
    res = {}
    for dev in ('cpu', 'cuda'):
        leaves = [t.to(dev).requires_grad_() for t in (m, c, f, o)]
        out, final_t, _ = rasterize_bev_gaussians_with_state(*leaves, b.to(dev), 2, height,
                                                             width, blend)
        grads = torch.autograd.grad(out, leaves, cot.to(dev))
        res[dev] = [t.detach().cpu() for t in (out, final_t, *grads)]
    for name, a, r in zip(('out', 'final_T', 'means', 'covs', 'features', 'opacities'),
                          res['cuda'], res['cpu']):
        scale = r.abs().max().clamp(min=1.0)
        torch.testing.assert_close(a, r, rtol=1e-5, atol=1e-5 * scale.item(),
                                   msg=lambda s: f'{name}: {s}')


# ------------------------------------------------------------------------------------------
# Bad input


def test_bad_inputs_raise_with_the_argument_name():
    m, c, f, o, b = random_gaussians(10, 3, 8, 8)
    call = rasterize_bev_gaussians
    with pytest.raises(ValueError, match=r'means must have shape \(10, 2\).*got \(10, 3\)'):
        call(torch.zeros(10, 3, dtype=torch.float64), c, f, o, b, 1, 8, 8)
    with pytest.raises(ValueError, match=r'covs must have shape \(10, 3\)'):
        call(m, c[:, :2], f, o, b, 1, 8, 8)
    with pytest.raises(ValueError, match=r'features must have shape \(N, C\)'):
        call(m, c, f[:, 0], o, b, 1, 8, 8)
    with pytest.raises(TypeError, match=r'opacities must have the dtype of features'):
        call(m, c, f, o.float(), b, 1, 8, 8)
    with pytest.raises(TypeError, match=r'features must be float32 or float64, got torch.float16'):
        call(m.half(), c.half(), f.half(), o.half(), b, 1, 8, 8)
    with pytest.raises(TypeError, match=r'batch_ids must be int64, got torch.int32'):
        call(m, c, f, o, b.int(), 1, 8, 8)
    with pytest.raises(ValueError, match=r'batch_ids must lie in \[0, batch_size = 2\), '
                                         r'got batch_ids\[3\] = 5'):
        call(m, c, f, o, torch.tensor([0] * 3 + [5] + [0] * 6), 2, 8, 8)
    with pytest.raises(ValueError, match=r'blend must be "alpha" or "sum", got "over"'):
        call(m, c, f, o, b, 1, 8, 8, 'over')
    with pytest.raises(ValueError, match=r'height must be >= 1, got 0'):
        call(m, c, f, o, b, 1, 0, 8)
    with pytest.raises(TypeError, match=r'height must be an int, got 8.0'):
        call(m, c, f, o, b, 1, 8.0, 8)
    with pytest.raises(ValueError, match=r'covs must be on the device of means \(cpu\), got meta'):
        call(m, c.to('meta'), f, o, b, 1, 8, 8)
    with pytest.raises(TypeError, match=r'means must be a torch.Tensor, got list'):
        call([[0.0, 0.0]], c, f, o, b, 1, 8, 8)


def test_wrapper_reads_no_values():
    # The wrapper leaves every value check to the kernels (the batch-id range included), so it
    # never waits for the device: on meta tensors (no data at all) it runs to the Meta kernel.
    m, c, f, o, b = (t.to('meta') for t in random_gaussians(10, 3, 8, 8))
    out = rasterize_bev_gaussians(m.requires_grad_(), c, f, o, b, 2, 8, 8)
    assert out.device.type == 'meta' and out.shape == (2, 3, 8, 8) and out.requires_grad


def test_kernel_checks_when_called_directly():
    m, c, f, o, b = random_gaussians(10, 3, 8, 8)
    fwd = OP.rasterize_bev_gaussians_forward
    with pytest.raises(ValueError,
                       match=r'\(CPU\): batch_ids must lie in \[0, batch_size = 1\).*= -1'):
        fwd(m, c, f, o, torch.full((10,), -1), 1, 8, 8, 'alpha')
    with pytest.raises(ValueError, match=r'blend must be "alpha" or "sum", got "max"'):
        fwd(m, c, f, o, b, 1, 8, 8, 'max')
    with pytest.raises(ValueError, match=r'means must have shape \(10, 2\).*got \(5, 2\)'):
        fwd(m[:5], c, f, o, b, 1, 8, 8, 'alpha')
    out, final_t, n_contrib, *lists = fwd(m, c, f, o, b, 1, 8, 8, 'alpha')
    with pytest.raises(ValueError, match=r'grad_out must have shape \(1, 3, 8, 8\)'):
        OP.rasterize_bev_gaussians_backward(out[:, :2], m, c, f, o, b, final_t, n_contrib, 1, 8,
                                            8, 'alpha', *lists)
    with pytest.raises(TypeError, match=r'n_contrib must be int32, got torch.int64'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib.long(), 1, 8,
                                            8, 'alpha', *lists)
    with pytest.raises(ValueError, match=r'\(CPU\): batch_ids must lie in'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, torch.full((10,), 1), final_t,
                                            n_contrib, 1, 8, 8, 'alpha', *lists)
    with pytest.raises(TypeError, match=r'tile_offsets and flatten_ids must be int32'):
        OP.rasterize_bev_gaussians_backward(out, m, c, f, o, b, final_t, n_contrib, 1, 8, 8,
                                            'alpha', lists[0], lists[1].long())
