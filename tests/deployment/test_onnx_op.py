"""The splatting op in ONNX: the exported node, the ONNX Runtime custom op (the op's own CPU
kernel) and the standard-operator lowering, against the torch op on the same Gaussians."""
from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import torch
from onnx_test_utils import (NAMES, check_pinned_fetch, export_splat, feed, gaussians,
                             need_custom_ops, need_onnx)

H, W = 20, 24

# (n, batch, larger variance px^2): small, wide (footprints beyond the whole grid), none at
# all, several samples
CASES = {'small': (60, 2, 3.0), 'wide': (40, 3, 2000.0), 'empty': (0, 2, 3.0),
         'batch4': (300, 4, 30.0)}
SPECIAL = ('degenerate', 'huge')


def degenerate() -> tuple[torch.Tensor, ...]:
    """Gaussians the kernels skip (not positive definite, opacity 0, far off the grid) or
    clamp (opacity 1), among ordinary ones."""
    means, covs, feats, opac, bids, ref = gaussians(8, 2, 5.0, grid=(H, W), seed=3)
    covs[0] = torch.tensor([1.0, 2.0, 1.0])      # det < 0
    covs[1] = torch.tensor([-1.0, 0.0, 2.0])     # s_xx < 0
    opac[2] = 0.0
    opac[3] = 1.0                                # alpha clamped at 0.99 near the centre
    means[4] = torch.tensor([-500.0, 30.0])      # far off the grid
    covs[5] = torch.tensor([1e-3, 0.0, 1e-3])    # sharp: one pixel or none
    return means, covs, feats, opac, bids, ref


def huge() -> tuple[torch.Tensor, ...]:
    """Isotropic Gaussians of radius 300 px (grid 20 x 24), one centred off the grid: each
    reaches every pixel, so a window sized at export time would have truncated them."""
    means = torch.tensor([[12.0, 10.0], [-40.0, 50.0]])
    covs = torch.tensor([[1e4, 0.0, 1e4], [9e3, 10.0, 1e4]])
    feats = torch.tensor([[1.0, -2.0, 0.5, 3.0], [0.5, 0.5, -1.0, 2.0]])
    return means, covs, feats, torch.tensor([0.9, 0.6]), torch.tensor([0, 1]), torch.zeros(2)


def case_args(case: str) -> tuple[torch.Tensor, ...]:
    if case == 'degenerate':
        return degenerate()
    if case == 'huge':
        return huge()
    return gaussians(*CASES[case], grid=(H, W))


def torch_op(args, blend: str) -> np.ndarray:
    from gaussianlss_ops import rasterize_bev_gaussians
    means, covs, feats, opac, bids, ref = args
    return rasterize_bev_gaussians(means, covs, feats, opac, bids, ref.shape[0], H, W,
                                   blend).numpy()


@pytest.fixture(scope='module')
def exported(tmp_path_factory):
    need_onnx()
    from gaussianlss_ops import has_ops
    if not has_ops():
        pytest.skip('the op library ops/_C*.so is not built')
    d = tmp_path_factory.mktemp('onnx_op')
    return {blend: export_splat(d / f'{blend}.onnx', H, W, blend) for blend in ('alpha', 'sum')}


def test_the_node_its_attributes_and_dynamic_axes(exported):
    import onnx

    from gaussianlss_ops.onnx import DOMAIN, OP_TYPE, THRESHOLDS
    model = onnx.load(str(exported['alpha']))
    onnx.checker.check_model(model, full_check=True)
    nodes = [n for n in model.graph.node if n.domain == DOMAIN]
    assert len(nodes) == 1 and nodes[0].op_type == OP_TYPE
    node = nodes[0]
    attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
    assert attrs['channels'] == 4 and attrs['height'] == H and attrs['width'] == W
    assert attrs['blend'] == b'alpha' and attrs['batch_size'] == 2
    for key, value in THRESHOLDS.items():
        assert attrs[key] == pytest.approx(value, rel=1e-6)
    assert len(node.input) == 6  # the traced batch size is the sixth input: dynamic batch
    # which TensorRT's ONNX parser hands to the TensorRT plugin as a shape input
    assert attrs['tensorrt_plugin_shape_input_indices'] == [5]
    assert len(node.output) == 1  # the BEV image only
    assert {(o.domain, o.version) for o in model.opset_import} >= {(DOMAIN, 1), ('', 17)}
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
            for i in model.graph.input}
    assert dims['means'] == ['num_gaussians', 2] and dims['batch_ref'] == ['batch']


@pytest.mark.parametrize('blend', ['alpha', 'sum'])
@pytest.mark.parametrize('case', [*CASES, *SPECIAL])
def test_custom_op_in_onnx_runtime_is_the_kernel(exported, blend, case):
    need_custom_ops()
    import onnxruntime as ort

    from gaussianlss_ops.onnx import session_options
    args = case_args(case)
    sess = ort.InferenceSession(str(exported[blend]), session_options(1),
                                providers=['CPUExecutionProvider'])
    out = sess.run(None, feed(args))[0]
    ref = torch_op(args, blend)
    assert out.shape == ref.shape == (args[5].shape[0], 4, H, W)
    np.testing.assert_array_equal(out, ref)  # the same kernel, the same bits


@pytest.mark.parametrize('case', [*CASES, *SPECIAL])
def test_standard_lowering_matches_the_kernel(exported, case):
    import onnx
    import onnxruntime as ort

    from gaussianlss_ops.onnx import DOMAIN, lower_to_standard_ops
    model = lower_to_standard_ops(onnx.load(str(exported['sum'])))
    assert not any(n.domain == DOMAIN for n in model.graph.node)
    assert all(o.domain != DOMAIN for o in model.opset_import)
    ops = {n.op_type for n in model.graph.node}
    assert {'Loop', 'TopK', 'ScatterElements'} <= ops
    # no custom-op library: plain ONNX Runtime
    sess = ort.InferenceSession(model.SerializeToString(), providers=['CPUExecutionProvider'])
    args = case_args(case)
    out = sess.run(None, feed(args))[0]
    ref = torch_op(args, 'sum')
    assert out.shape == ref.shape
    # the same decisions (1/255 cut, 0.99 clamp, footprint); float32 sums in another order
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-5 * max(1.0, float(np.abs(ref).max())))
    if case == 'huge':  # the footprints reach every pixel of both samples: nothing truncated
        assert (np.abs(out).sum(1) > 0).all()


def test_standard_lowering_is_exact_when_pixels_are_shared_on_several_threads(exported, tmp_path):
    """10,000 sharp Gaussians of 64 channels on one 20x24 sample: each loop step adds
    thousands of pairs into the same few hundred pixels, and ONNX Runtime runs on 4 intra-op
    threads. An add that several threads may split (ONNX Runtime's ScatterND with
    reduction='add', which loses colliding additions) is off here by 10 % to 25 % of the
    output's range, and differs from call to call."""
    import onnx
    import onnxruntime as ort

    from gaussianlss_ops import rasterize_bev_gaussians
    from gaussianlss_ops.onnx import lower_to_standard_ops
    path = export_splat(tmp_path / 'sum64.onnx', H, W, 'sum', channels=64)
    model = lower_to_standard_ops(onnx.load(str(path)))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 4
    sess = ort.InferenceSession(model.SerializeToString(), opts,
                                providers=['CPUExecutionProvider'])
    args = gaussians(10000, 1, 3.0, channels=64, grid=(H, W))
    ref = rasterize_bev_gaussians(*args[:5], 1, H, W, 'sum').numpy()
    scale = float(np.abs(ref).max())
    for _ in range(3):
        out = sess.run(None, feed(args))[0]
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-5 * scale)


def test_standard_lowering_refuses_alpha_blending(exported):
    import onnx

    from gaussianlss_ops.onnx import lower_to_standard_ops
    with pytest.raises(ValueError, match="needs blend='sum'.*blend='alpha'"):
        lower_to_standard_ops(onnx.load(str(exported['alpha'])))


def test_symbolic_of_the_torch_op_itself(tmp_path):
    """Tracing torch.ops.gaussian_lss.rasterize_bev_gaussians_forward directly (the
    registered symbolic): the batch is the traced constant, an attribute only."""
    need_custom_ops()
    import onnx
    import onnxruntime as ort

    from gaussianlss_ops.onnx import register_symbolic, session_options

    class Direct(torch.nn.Module):
        def forward(self, means, covs, feats, opac, bids):
            return torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
                means, covs, feats, opac, bids, 3, H, W, 'sum')[0]

    register_symbolic(17)
    args = gaussians(50, 3, 10.0, grid=(H, W))
    path = tmp_path / 'direct.onnx'
    torch.onnx.export(Direct(), args[:5], str(path), opset_version=17, input_names=NAMES[:5],
                      dynamic_axes={k: {0: 'n'} for k in NAMES[:5]})
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    node = [n for n in model.graph.node if n.domain == 'gaussian_lss'][0]
    assert len(node.input) == 5
    # a static batch: no shape input for TensorRT either
    assert 'tensorrt_plugin_shape_input_indices' not in {a.name for a in node.attribute}
    sess = ort.InferenceSession(str(path), session_options(1), providers=['CPUExecutionProvider'])
    other = gaussians(80, 3, 10.0, grid=(H, W), seed=5)  # another N
    out = sess.run(None, {k: v.numpy() for k, v in zip(NAMES[:5], other[:5])})[0]
    np.testing.assert_array_equal(out, torch_op(other, 'sum'))


def test_kernel_errors_reach_onnx_runtime(exported):
    need_custom_ops()
    import onnxruntime as ort
    from onnxruntime.capi.onnxruntime_pybind11_state import InvalidArgument

    from gaussianlss_ops.onnx import session_options
    sess = ort.InferenceSession(str(exported['alpha']), session_options(1),
                                providers=['CPUExecutionProvider'])
    args = list(gaussians(10, 2, 3.0, grid=(H, W)))
    args[3] = args[3].clone()
    args[3][4] = 1.5
    with pytest.raises(InvalidArgument, match=r'opacities must lie in \[0, 1\], got '
                                              r'opacities\[4\] = 1\.5'):
        sess.run(None, feed(args))
    args = list(gaussians(10, 2, 3.0, grid=(H, W)))
    args[4] = torch.full_like(args[4], 2)  # batch id 2 of a batch of 2
    with pytest.raises(InvalidArgument, match='batch_ids must lie in'):
        sess.run(None, feed(args))


def test_missing_custom_ops_library_names_the_build(monkeypatch):
    from gaussianlss_ops import onnx as ops_onnx
    monkeypatch.setattr(ops_onnx, '_library_candidates', lambda: [])
    assert not ops_onnx.has_custom_ops_library()
    with pytest.raises(RuntimeError, match='fetch_onnxruntime_headers.py.*build_ext --inplace'):
        ops_onnx.custom_ops_library()


def test_header_fetch_checks_the_pinned_sums(tmp_path):
    """tools/deployment/fetch_onnxruntime_headers.py on a local zip: the pinned sums decide."""
    from tools.deployment import fetch_onnxruntime_headers as fetch

    good, bad = b'#define ORT_API_VERSION 24\n', b'#define ORT_API_VERSION 99\n'
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w') as zf:
        zf.writestr('mod@v1/onnxruntime_c_api.h', good)
        zf.writestr('mod@v1/onnxruntime_ep_c_api.h', bad)
    pins = check_pinned_fetch(tmp_path, buf.getvalue(), '.zip', 'mod@v1/',
                              ('onnxruntime_c_api.h', 'onnxruntime_ep_c_api.h'), good, bad,
                              fetch.fetch, fetch.present)
    # the repository's pins: the header the library is built against declares API 24
    real = fetch.load_pins()
    assert real['ort_api_version'] == 24 and set(real['files']) == set(pins['files'])
    assert json.loads(fetch.PINS.read_text())['url'].startswith('https://proxy.golang.org/')
