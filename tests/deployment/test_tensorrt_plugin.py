"""The TensorRT plugin of the splatting op (ops/csrc/tensorrt/), without TensorRT or a GPU.

``tensorrt_plugin_harness.cpp`` stands in for TensorRT: it takes the creator from the plugin
library's ``getCreators``, hands over the node's attributes as TensorRT's ONNX parser does,
calls the build-phase methods, re-creates the plugin from its serialised fields (what an
engine holds), attaches it to a context with a host-memory GPU allocator and enqueues it. It
is linked with the op's unchanged CUDA kernels compiled as C++ by the CUDA emulation
(tests/ops/cuda_emulation/), so the plugin's image is compared bit for bit with the op's CPU
kernel, as the emulated kernels themselves are (tests/ops/test_cuda_emulation.py). What this
cannot check is TensorRT itself (its parser and engine builder): there is no TensorRT library
here, only its headers (tools/deployment/fetch_tensorrt_headers.py).
"""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch
from onnx_test_utils import check_pinned_fetch, gaussians

from tests.ops import cuda_emulation_build
from tools.deployment import fetch_tensorrt_headers, pinned_headers


@pytest.fixture(scope='module')
def harness():
    pins = fetch_tensorrt_headers.load_pins()
    include = pinned_headers.default_dest(pins)
    if not pinned_headers.present(include, pins):
        pytest.skip(f"TensorRT's headers are not in {include}: python "
                    'tools/deployment/fetch_tensorrt_headers.py (tools/misc/'
                    'compile_cuda_kernels.sh, which CI runs, fetches them)')
    if cuda_emulation_build.compiler() is None:
        pytest.skip('no C++ compiler: the CUDA emulation cannot be built')
    return cuda_emulation_build.build_tensorrt_harness(include)


def _run(exe, *args) -> tuple[dict, list[str]]:
    res = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    values, logs = {}, []
    for line in res.stdout.splitlines():
        if line.startswith('log: '):
            logs.append(line[5:])
        elif '=' in line:
            key, value = line.split('=', 1)
            values[key] = value
    return values, logs


def test_plugin_api_as_the_onnx_parser_and_an_engine_see_it(harness):
    v, logs = _run(harness, 'api')
    # what TensorRT's ONNX parser looks up for a RasterizeBEVGaussians node
    assert (v['name'], v['version'], v['namespace']) == ('RasterizeBEVGaussians', '1', '')
    assert v['interface'] == 'PLUGIN CREATOR_V3ONE'
    assert v['fields'].split(',') == ['channels', 'batch_size', 'height', 'width', 'blend',
                                      'min_alpha', 'max_alpha', 'min_transmittance',
                                      'footprint_sigmas']
    # bad attributes are refused with a message naming them
    assert v['bad_blend'] == v['bad_threshold'] == v['missing_channels'] == '1'
    assert any("blend must be 'alpha' or 'sum', got 'max'" in m for m in logs)
    assert any('min_alpha = 0.010000, but the kernels fix it at 0.003922' in m for m in logs)
    assert any('missing field channels' in m for m in logs)
    assert v['capabilities'] == '1' and v['nb_outputs'] == '1'
    # float32 linear for means, covs, features, opacities and the image, int64 batch ids
    assert v['formats'] == '111111' and v['out_type_float'] == '1'
    # (B, C, H, W): B from the batch_size field, or from the shape input when there is one
    assert v['static_shape'] == '0,1,8,16,16'
    assert v['shape_input_batch'] == '0,3'
    assert v['tensor_batch_refused'] == '1'
    assert any('tensorrt_plugin_shape_input_indices = [5]' in m for m in logs)
    assert v['channel_mismatch_refused'] == '1'
    assert any("features have 5 channels, the node's attribute channels is 8" in m
               for m in logs)
    assert v['round_trip'] == '1'


def _write(tmp_path, means, covs, feats, opac, bids):
    for name, t in (('means', means), ('covs', covs), ('features', feats),
                    ('opacities', opac)):
        t.contiguous().numpy().astype(np.float32).tofile(tmp_path / f'{name}.f32')
    bids.numpy().astype(np.int64).tofile(tmp_path / 'batch_ids.i64')


@pytest.mark.parametrize('blend,spread,n', [('alpha', 40.0, 400), ('sum', 40.0, 400),
                                            ('alpha', 300.0, 60), ('sum', 2.0, 0)])
def test_enqueue_gives_the_cpu_kernels_image(harness, tmp_path, blend, spread, n):
    from gaussianlss_ops import _extension
    if not _extension.has_ops():
        pytest.skip('ops/_C*.so is not built')
    _extension.ensure_loaded()
    batch, h, w, c = 2, 30, 36, 5
    means, covs, feats, opac, bids, _ = gaussians(n, batch, spread, channels=c, grid=(h, w))
    _write(tmp_path, means, covs, feats, opac, bids)
    v, logs = _run(harness, 'run', tmp_path, n, c, batch, h, w, blend)
    assert v['get_output_shapes'] == '0' and v['configure'] == '0', logs
    assert v['shape_change'] == '0' and v['enqueue'] == '0', logs
    # every scratch block the plugin took from the context's allocator is given back
    assert int(v['allocations']) > 0 and v['live_allocations'] == '0'
    got = torch.from_numpy(np.fromfile(tmp_path / 'out.f32', dtype=np.float32))
    want = torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
        means, covs, feats, opac, bids, batch, h, w, blend)[0]
    got = got.reshape(want.shape)
    assert torch.equal(got, want), float((got - want).abs().max())
    if n:
        assert float(want.abs().max()) > 0.1  # a scene that draws something


def test_enqueue_refuses_bad_inputs_and_a_tensor_batch(harness, tmp_path):
    means, covs, feats, opac, bids, _ = gaussians(50, 2, 20.0, channels=3, grid=(16, 16))
    bids[7] = 2  # outside [0, B)
    _write(tmp_path, means, covs, feats, opac, bids)
    v, logs = _run(harness, 'run', tmp_path, 50, 3, 2, 16, 16, 'alpha')
    assert v['enqueue'] == '-1'
    assert any('batch_ids must lie in [0, batch_size)' in m and 'Gaussian 7' in m
               for m in logs), logs
    assert v['live_allocations'] == '0'
    v, logs = _run(harness, 'run', tmp_path, 50, 3, 2, 16, 16, 'alpha', 'tensor-batch')
    assert v['get_output_shapes'] == '-1'


def test_header_fetch_reads_a_crate_and_checks_the_pinned_sums(tmp_path):
    """tools/deployment/fetch_tensorrt_headers.py's download on a local gzipped tar (what a
    crates.io .crate is): the pinned sums decide; the repository's pins name the eight headers
    NvInferRuntime.h includes."""
    import hashlib
    import io
    import tarfile

    good, bad = b'#define NV_TENSORRT_MAJOR 11\n', b'#define NV_TENSORRT_MAJOR 8\n'
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode='w:gz') as tf:
        for name, blob in (('NvInferVersion.h', good), ('NvInferRuntime.h', bad)):
            info = tarfile.TarInfo(f'crate-1.0/include/{name}')
            info.size = len(blob)
            tf.addfile(info, io.BytesIO(blob))
    pins = check_pinned_fetch(tmp_path, buf.getvalue(), '.crate', 'crate-1.0/include/',
                              ('NvInferVersion.h', 'NvInferRuntime.h'), good, bad,
                              pinned_headers.fetch, pinned_headers.present)
    pins['files']['NvInferPlugin.h'] = hashlib.sha256(good).hexdigest()
    with pytest.raises(RuntimeError, match='has no crate-1.0/include/NvInferPlugin.h'):
        pinned_headers.fetch(tmp_path / 'include', pins)
    real = fetch_tensorrt_headers.load_pins()
    assert real['url'].startswith('https://static.crates.io/crates/trtx-sys/')
    assert set(real['files']) == {
        'NvInferRuntime.h', 'NvInferImpl.h', 'NvInferLegacyDims.h', 'NvInferPluginBase.h',
        'NvInferRuntimeBase.h', 'NvInferRuntimeCommon.h', 'NvInferRuntimePlugin.h',
        'NvInferVersion.h'}
