"""ONNX export of the splatting op (``gaussianlss_ops.onnx``) and its ONNX Runtime custom op.

**The node.** :func:`gaussianlss_ops.rasterize_bev_gaussians` exports (torch 2.1's TorchScript
exporter, ``torch.onnx.export``) as one node of the custom domain :data:`DOMAIN`::

    out = gaussian_lss::RasterizeBEVGaussians(means, covs, features, opacities, batch_ids
                                              [, batch_size])

============  ==============  ====================================================
input         type, shape     meaning (the op's arguments, ``docs/ops.md``)
============  ==============  ====================================================
means         float32 (N, 2)  centres, BEV pixels (x = column, y = row)
covs          float32 (N, 3)  ``(s_xx, s_xy, s_yy)``, pixel^2
features      float32 (N, C)  features
opacities     float32 (N,)    opacities in [0, 1]
batch_ids     int64 (N,)      sample of each Gaussian, in [0, B)
batch_size    int64 ()        optional: B at run time (present when the batch axis is
                              dynamic; without it the ``batch_size`` attribute is B)
============  ==============  ====================================================

and one output, the (B, C, H, W) float32 image. ``N`` (after the view transformer's opacity
filter) is dynamic; so is ``B`` when the batch size comes from a traced shape, as in a model.
Attributes (:data:`ATTRIBUTES`): ``channels`` (C), ``batch_size`` (B at export),
``height``, ``width``, ``blend`` (``"alpha"`` or ``"sum"``) and the op's fixed thresholds,
recorded so a reader of the graph (or another runtime) needs no other source:
``min_alpha`` = 1/255 (``o g`` below it is skipped), ``max_alpha`` = 0.99 (the alpha clamp),
``min_transmittance`` = 1e-4 (alpha blending stops before T would drop below it),
``footprint_sigmas`` = 3 (per-Gaussian radius ``ceil(3 sqrt(lambda_max))`` pixels). The kernels
fix these values (``ops/csrc/rasterize_bev_gaussians_constants.h``); the runtime kernel rejects
a node whose attributes differ. With the ``batch_size`` input the node also carries
``tensorrt_plugin_shape_input_indices = [5]`` (:data:`TRT_SHAPE_INPUTS`): TensorRT's ONNX parser
then hands that input to the TensorRT plugin (``ops/csrc/tensorrt/``) as a shape input, whose
value the plugin's output shape needs at build time; other runtimes ignore it.

**How the node gets there.** Two routes emit the same node:

* :func:`register_symbolic` registers a symbolic for the torch op
  ``gaussian_lss::rasterize_bev_gaussians_forward`` (``torch.onnx.register_custom_op_symbolic``),
  for code that traces the op itself. The tracer records an op's ``int`` arguments as
  constants, so the batch size is then static;
* :func:`gaussianlss_ops.rasterize_bev_gaussians` (and ``..._with_state``), called during an
  export with a batch size that is a traced shape (``features.shape[0]`` inside a traced
  model is a 0-dim tensor), goes through :class:`RasterizeExport`, whose ``symbolic`` adds
  the batch size as the node's sixth input, so the batch axis stays dynamic.

The node has one output, the BEV image: the torch op's other outputs (``final_T``,
``n_contrib``, ``tile_offsets``, ``flatten_ids``, ``row_spans``: what its backward needs) are not
exported, and a graph that uses them does not export.

**ONNX Runtime.** :func:`custom_ops_library` is the path of the custom-op library built from
``ops/csrc/onnxruntime/`` (``gaussianlss_ops/_onnxruntime*.so``), to pass to
``onnxruntime.SessionOptions.register_custom_ops_library``; it runs the node through the
op's C++ CPU kernel (:func:`session_options` does both steps; :func:`create_session` opens
a CPU session for any exported file, registering the library only when the graph has
``gaussian_lss`` nodes, and needs neither mmdet3d nor the plugin). Without any custom op:
:func:`lower_to_standard_ops` (``gaussianlss_ops.onnx_lowering``) rewrites ``blend='sum'``
nodes into standard ONNX operators.
"""
from __future__ import annotations

import glob
import os.path as osp
import warnings
from typing import Any

import torch
from torch import Tensor

__all__ = ['DOMAIN', 'OP_TYPE', 'DOMAIN_VERSION', 'ATTRIBUTES', 'THRESHOLDS', 'TRT_SHAPE_INPUTS',
           'ORT_BUILD_HINT',
           'register_symbolic', 'RasterizeExport', 'export_forward', 'custom_ops_library',
           'has_custom_ops_library', 'session_options', 'uses_custom_ops', 'create_session',
           'lower_to_standard_ops']

DOMAIN = 'gaussian_lss'
OP_TYPE = 'RasterizeBEVGaussians'
DOMAIN_VERSION = 1
#: the op's fixed thresholds, as node attributes (the values of ops/reference.py and the
#: kernels' rasterize_bev_gaussians_constants.h)
THRESHOLDS = {'min_alpha': 1.0 / 255.0, 'max_alpha': 0.99, 'min_transmittance': 1e-4,
              'footprint_sigmas': 3.0}
ATTRIBUTES = ('channels', 'batch_size', 'height', 'width', 'blend') + tuple(THRESHOLDS)
#: with the batch_size input: [5], for TensorRT's ONNX parser (ops/csrc/tensorrt/)
TRT_SHAPE_INPUTS = 'tensorrt_plugin_shape_input_indices'
ORT_BUILD_HINT = (
    "fetch ONNX Runtime's C API header first "
    '(`python tools/deployment/fetch_onnxruntime_headers.py`, which tools/bootstrap.sh runs), '
    'then build from the repository root with '
    '`python setup.py build_ext --inplace` (or `pip install --no-build-isolation -e .`)')

_SYMBOLIC_OPSETS: set[int] = set()


def _emit(g, means, covs, features, opacities, batch_ids, batch_value, batch_size: int,
          height: int, width: int, blend: str, channels: int | None = None):
    """The custom node in graph ``g`` (``batch_value``: the dynamic batch size or None;
    ``channels``: C, else read from the features' traced type)."""
    from torch.onnx import symbolic_helper as sh

    if channels is None:
        sizes = sh._get_tensor_sizes(features)
        channels = sizes[1] if sizes is not None and len(sizes) == 2 else None
    if channels is None:
        raise ValueError('rasterize_bev_gaussians: the ONNX export needs the feature channel '
                         'count C (features (N, C)) to be static')
    if blend not in ('alpha', 'sum'):
        raise ValueError(f"rasterize_bev_gaussians: blend must be 'alpha' or 'sum', got "
                         f'{blend!r}')
    inputs = [means, covs, features, opacities, batch_ids]
    extra = {}
    if batch_value is not None:
        batch_value = g.op('Cast', batch_value, to_i=7)  # INT64
        batch_value = g.op('Reshape', batch_value,
                           g.op('Constant', value_t=torch.tensor([], dtype=torch.int64)))
        inputs.append(batch_value)
        # TensorRT's ONNX parser hands the inputs listed here to the plugin as shape inputs:
        # the plugin's output shape (B, C, H, W) needs B's value at build time
        extra[f'{TRT_SHAPE_INPUTS}_i'] = [len(inputs) - 1]
    out = g.op(f'{DOMAIN}::{OP_TYPE}', *inputs, channels_i=int(channels),
               batch_size_i=int(batch_size), height_i=int(height), width_i=int(width),
               blend_s=blend, **{f'{k}_f': v for k, v in THRESHOLDS.items()}, **extra)
    shape = [None if batch_value is not None else int(batch_size), int(channels), int(height),
             int(width)]
    out.setType(features.type().with_sizes(shape))
    return out


def _op_symbolic(g, means, covs, features, opacities, batch_ids, batch_size, height, width,
                 blend):
    from torch.onnx import symbolic_helper as sh

    ints = []
    for name, v in (('batch_size', batch_size), ('height', height), ('width', width)):
        if not sh._is_constant(v):
            raise ValueError(f'rasterize_bev_gaussians_forward: {name} must be a constant in '
                             f'the ONNX export')
        ints.append(sh._parse_arg(v, 'i'))
    out = _emit(g, means, covs, features, opacities, batch_ids, None, *ints,
                sh._parse_arg(blend, 's'))
    return out, None, None, None, None, None


def register_symbolic(opset: int = 17) -> None:
    """Register the ONNX symbolic of ``gaussian_lss::rasterize_bev_gaussians_forward`` for
    ``opset`` (idempotent). Only its ``out`` exports (the node's one output)."""
    if opset in _SYMBOLIC_OPSETS:
        return
    torch.onnx.register_custom_op_symbolic('gaussian_lss::rasterize_bev_gaussians_forward',
                                           _op_symbolic, opset)
    _SYMBOLIC_OPSETS.add(opset)


class RasterizeExport(torch.autograd.Function):
    """The op during an ONNX export with a traced (dynamic) batch size: the forward runs the
    op with the export-time batch, the symbolic emits the node with the batch as an input.
    No backward (an export only)."""

    @staticmethod
    def forward(ctx, means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                batch_ids: Tensor, batch_value: Tensor, batch_size: int, height: int,
                width: int, blend: str, channels: int):  # type: ignore[override]
        out, final_t, n_contrib = torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
            means, covs, features, opacities, batch_ids, batch_size, height, width, blend)[:3]
        return out, final_t, n_contrib

    @staticmethod
    def symbolic(g, means, covs, features, opacities, batch_ids, batch_value, batch_size,
                 height, width, blend, channels):
        return (_emit(g, means, covs, features, opacities, batch_ids, batch_value, batch_size,
                      height, width, blend, channels), None, None)


def export_forward(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                   batch_ids: Tensor, batch_size: Any, height: int, width: int,
                   blend: str) -> tuple[Tensor, Tensor, Tensor]:
    """``(out, final_T, n_contrib)`` of the op inside ``torch.onnx.export``: through
    :class:`RasterizeExport` when ``batch_size`` is a traced 0-dim tensor, else the op."""
    if isinstance(batch_size, Tensor):
        with warnings.catch_warnings():  # the export-time value, for the forward only
            warnings.simplefilter('ignore', torch.jit.TracerWarning)
            static = int(batch_size)
            channels = int(features.shape[1]) if features.dim() == 2 else 0
        return RasterizeExport.apply(means, covs, features, opacities, batch_ids, batch_size,
                                     static, int(height), int(width), blend, channels)
    register_symbolic(torch.onnx._globals.GLOBALS.export_onnx_opset_version)
    return torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
        means, covs, features, opacities, batch_ids, batch_size, height, width, blend)[:3]


# --------------------------------------------------------------------- ONNX Runtime


def _library_candidates() -> list[str]:
    here = osp.dirname(osp.abspath(__file__))
    return sorted(glob.glob(osp.join(here, '_onnxruntime*.so')))


def has_custom_ops_library() -> bool:
    """Whether the ONNX Runtime custom-op library is built (never raises)."""
    return bool(_library_candidates())


def custom_ops_library() -> str:
    """Path of the ONNX Runtime custom-op library (``gaussianlss_ops/_onnxruntime*.so``).

    It also loads the op's compiled library (``ops/_C*.so``, whose CPU kernel the custom op
    calls) and with it libtorch, into this process: the custom-op library resolves both
    there. Pass the path to ``onnxruntime.SessionOptions.register_custom_ops_library``.

    Raises:
        RuntimeError: the library is not built (the message names the build commands), or
            ``ops/_C*.so`` cannot be loaded.
    """
    found = _library_candidates()
    if not found:
        raise RuntimeError(
            'the ONNX Runtime custom-op library of the splatting op (gaussianlss_ops/'
            f'_onnxruntime*.so next to {__file__}) is not built: {ORT_BUILD_HINT}')
    from ._extension import ensure_loaded
    ensure_loaded()
    return found[0]


def session_options(threads: int | None = None):
    """``onnxruntime.SessionOptions`` with the custom-op library registered.

    Args:
        threads: ONNX Runtime's intra-op threads (and torch's, which the op's kernel uses);
            None leaves both at their defaults.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.register_custom_ops_library(custom_ops_library())
    if threads is not None:
        opts.intra_op_num_threads = int(threads)
        torch.set_num_threads(int(threads))
    return opts


def uses_custom_ops(proto_or_path: Any) -> bool:
    """Whether the graph has ``gaussian_lss`` nodes (they need the custom-op library)."""
    import onnx

    proto = proto_or_path if isinstance(proto_or_path, onnx.ModelProto) else \
        onnx.load(str(proto_or_path))

    def walk(graph):
        for node in graph.node:
            if node.domain == DOMAIN:
                return True
            for attr in node.attribute:
                if attr.g is not None and attr.g.node and walk(attr.g):
                    return True
        return False

    return walk(proto.graph)


def create_session(path: Any, threads: int | None = None):
    """An ``onnxruntime.InferenceSession`` on the CPU for an exported file.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads of ONNX Runtime (and of torch, whose kernel runs the
            custom node); None: the libraries' defaults.

    Raises:
        RuntimeError: the graph has ``gaussian_lss`` nodes and the custom-op library is not
            built (the message names the build command).
    """
    import onnxruntime as ort

    if uses_custom_ops(path):
        opts = session_options(threads)
    else:
        opts = ort.SessionOptions()
        if threads is not None:
            opts.intra_op_num_threads = int(threads)
    return ort.InferenceSession(str(path), opts, providers=['CPUExecutionProvider'])


def lower_to_standard_ops(model, **kwargs):
    """:func:`gaussianlss_ops.onnx_lowering.lower_to_standard_ops` (imports onnx)."""
    from .onnx_lowering import lower_to_standard_ops as lower
    return lower(model, **kwargs)
