"""ONNX export of the segmentor and the BEVDet-style detector: plain tensors in, head maps out.

The export modules wrap a built model and run its own ``_forward`` (backbone, neck, view
transformer, BEV decoder/encoder, heads), with the cameras handed over as tensors
(``batch_inputs_dict['cameras']``, :meth:`..camera_bev_base.CameraBEVBase.extract_bev_feat`)
instead of the data samples' metainfo, so the graph is exactly the model's forward:

============================  =================================================================
ONNX input                    meaning
============================  =================================================================
``imgs`` (B, N, 3, H, W)      images normalised by the config's data preprocessor, float32
``lidar2img`` (B, N, 4, 4)    ``cam2img @ lidar2cam`` per view, float64
``img_aug_matrix`` (B, N, 4, 4)  image augmentation (BEVFusion layout), float64
``lidar_aug_matrix`` (B, 4, 4)   BEV augmentation, float64
============================  =================================================================

(the matrices of :class:`..structures.CameraInputs`, float64 because the view transformer
combines them in double). Outputs: the segmentation head's logits (``vehicle/seg``,
``vehicle/center``, ``vehicle/offset``, ...), or the detector's raw CenterHead maps
``task{t}.{reg,height,dim,rot,vel,heatmap}`` (box decoding stays in Python, as mmdeploy does
for mmdet3d's detectors: :mod:`.runtime`). The batch axis and the number of splatted
Gaussians are dynamic; the image and BEV sizes are the export's.

The view transformer's camera geometry inverts 3x3 and 2x2 matrices (``torch.linalg.inv``),
which ONNX has no standard operator for: :func:`small_inverse_symbolics` lowers them, during
the export only, to the closed-form adjugate over standard operators.
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from projects.GaussianLSS.gaussianlss.structures import CameraInputs

__all__ = ['INPUT_NAMES', 'OPSET', 'SegmentorExport', 'DetectorExport', 'export_module',
           'model_kind', 'inputs_from_batch', 'inputs_from_data', 'export_onnx',
           'small_inverse_symbolics', 'read_metadata', 'check_splat_mode', 'float64_to_float32',
           'has_float64']

INPUT_NAMES = ('imgs', 'lidar2img', 'img_aug_matrix', 'lidar_aug_matrix')
#: ONNX opset of the exports (ScatterElements with reduction='add' needs 16)
OPSET = 17
METADATA_KEY = 'gaussianlss'


class _ExportBase(nn.Module):
    """The model's ``_forward`` on tensors."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.output_names: list[str] = []

    def head_outputs(self, imgs: Tensor, lidar2img: Tensor, img_aug_matrix: Tensor,
                     lidar_aug_matrix: Tensor) -> Any:
        vt = self.model.view_transform
        image_size = None if vt.image_size is not None or vt.feature_stride is not None \
            else (int(imgs.shape[-2]), int(imgs.shape[-1]))
        cameras = CameraInputs(lidar2img, img_aug_matrix, lidar_aug_matrix, image_size)
        # the model's own forward; no data samples (the cameras come as tensors)
        return self.model._forward(dict(imgs=imgs, cameras=cameras), [])


class SegmentorExport(_ExportBase):
    """``GaussianLSSSegmentor`` -> the BEV head's logits, in :attr:`output_names` order."""

    def forward(self, imgs: Tensor, lidar2img: Tensor, img_aug_matrix: Tensor,
                lidar_aug_matrix: Tensor) -> tuple[Tensor, ...]:
        preds = self.head_outputs(imgs, lidar2img, img_aug_matrix, lidar_aug_matrix)
        self.output_names = list(preds)
        return tuple(preds[k] for k in self.output_names)

    @staticmethod
    def unflatten(names: Sequence[str], outputs: Sequence[Tensor]) -> dict[str, Tensor]:
        """The head's prediction dict (what ``bev_head.predict`` takes)."""
        return dict(zip(names, outputs))


class DetectorExport(_ExportBase):
    """``GaussianLSSBEVDet`` with a CenterHead -> its raw maps ``task{t}.{key}`` (and with a
    segmentation head its logits ``seg.{name}``)."""

    def forward(self, imgs: Tensor, lidar2img: Tensor, img_aug_matrix: Tensor,
                lidar_aug_matrix: Tensor) -> tuple[Tensor, ...]:
        out = self.head_outputs(imgs, lidar2img, img_aug_matrix, lidar_aug_matrix)
        det, seg = (out['det'], out['seg']) if isinstance(out, dict) else (out, {})
        names, tensors = [], []
        for t, per_level in enumerate(det):  # CenterHead: tasks x levels (one) x dict
            if len(per_level) != 1:
                raise ValueError(f'the export supports one BEV level per task, got '
                                 f'{len(per_level)} for task {t}')
            for key, value in per_level[0].items():
                names.append(f'task{t}.{key}')
                tensors.append(value)
        for key, value in seg.items():
            names.append(f'seg.{key}')
            tensors.append(value)
        self.output_names = names
        return tuple(tensors)

    @staticmethod
    def unflatten(names: Sequence[str], outputs: Sequence[Tensor]
                  ) -> tuple[tuple[list[dict[str, Tensor]], ...], dict[str, Tensor]]:
        """``(preds_dicts, seg_preds)``: CenterHead's ``predict_by_feat`` input (tasks of
        one-level lists of dicts) and the segmentation logits (empty without a seg head)."""
        tasks: dict[int, dict[str, Tensor]] = {}
        seg = {}
        for name, value in zip(names, outputs):
            head, key = name.split('.', 1)
            if head == 'seg':
                seg[key] = value
            else:
                tasks.setdefault(int(head[len('task'):]), {})[key] = value
        return tuple([tasks[t]] for t in sorted(tasks)), seg


def model_kind(model: nn.Module) -> str:
    """``'segmentor'`` or ``'detector'`` (the models the export supports)."""
    from projects.GaussianLSS.gaussianlss.detectors import GaussianLSSBEVDet
    from projects.GaussianLSS.gaussianlss.segmentors import GaussianLSSSegmentor

    if isinstance(model, GaussianLSSSegmentor):
        return 'segmentor'
    if isinstance(model, GaussianLSSBEVDet):
        if not hasattr(model.bbox_head, 'predict_by_feat') or \
                not hasattr(model.bbox_head, 'task_heads'):
            raise ValueError(f'the ONNX export supports the BEVDet-style detector with '
                             f"mmdet3d's CenterHead, got {type(model.bbox_head).__name__}")
        return 'detector'
    raise ValueError(f'the ONNX export supports GaussianLSSSegmentor and GaussianLSSBEVDet '
                     f'(CenterHead), got {type(model).__name__}')


def export_module(model: nn.Module) -> _ExportBase:
    """The export wrapper of ``model`` (eval mode)."""
    kind = model_kind(model)
    wrapper = SegmentorExport(model) if kind == 'segmentor' else DetectorExport(model)
    return wrapper.eval()


def inputs_from_batch(model: nn.Module, data_batch: dict) -> tuple[tuple[Tensor, ...], list]:
    """The ONNX inputs of a dataloader batch, through the model's own data preprocessor.

    Returns:
        ``((imgs, lidar2img, img_aug_matrix, lidar_aug_matrix), data_samples)``.
    """
    data = model.data_preprocessor(data_batch, False)
    return inputs_from_data(data), data['data_samples']


def inputs_from_data(data: dict) -> tuple[Tensor, ...]:
    """The ONNX inputs of a batch already through the data preprocessor (what it returns:
    ``inputs['imgs']`` and the data samples with their camera metainfo).

    Returns:
        ``(imgs, lidar2img, img_aug_matrix, lidar_aug_matrix)``.
    """
    imgs = data['inputs']['imgs']
    cams = CameraInputs.from_metainfo(data['data_samples'], imgs.shape[1], imgs.device)
    return (imgs, cams.lidar2img, cams.img_aug, cams.lidar_aug)


def check_splat_mode(model: nn.Module, splat: str) -> None:
    """``splat='standard'`` needs ``blend='sum'`` (ValueError otherwise)."""
    if splat not in ('custom', 'standard'):
        raise ValueError(f"splat must be 'custom' (one gaussian_lss node) or 'standard' "
                         f"(standard ONNX operators only), got {splat!r}")
    blend = getattr(model.view_transform, 'blend', None)
    if splat == 'standard' and blend not in (None, 'sum'):
        raise ValueError(
            f"--splat standard lowers the splat to standard ONNX operators, which is only "
            f"possible for blend='sum' (order-free); this model's view transformer has "
            f"blend={blend!r} (front-to-back alpha compositing needs the Gaussians sorted "
            f"per pixel). Export with --splat custom (the gaussian_lss custom node), or use a "
            f"model trained with view_transform.blend='sum'")


# ------------------------------------------------------------------ export-time symbolics

def _inverse_symbolic(g, x):
    """Closed-form inverse of (..., n, n) matrices, n = 2 or 3, over standard operators."""
    from torch.onnx import symbolic_helper as sh

    sizes = sh._get_tensor_sizes(x)
    n = sizes[-1] if sizes else None
    if n not in (2, 3) or sizes[-2] != n:
        raise ValueError(f'the ONNX export lowers torch.linalg.inv for 2x2 and 3x3 matrices '
                         f'only, got shape {sizes}')

    def entry(i, j):  # x[..., i, j] keeping the two matrix axes (..., 1, 1)
        return g.op('Slice', x, g.op('Constant', value_t=torch.tensor([i, j])),
                    g.op('Constant', value_t=torch.tensor([i + 1, j + 1])),
                    g.op('Constant', value_t=torch.tensor([-2, -1])))

    m = [[entry(i, j) for j in range(n)] for i in range(n)]
    mul, sub = (lambda a, b: g.op('Mul', a, b)), (lambda a, b: g.op('Sub', a, b))
    if n == 2:
        det = sub(mul(m[0][0], m[1][1]), mul(m[0][1], m[1][0]))
        adj = [[m[1][1], g.op('Neg', m[0][1])], [g.op('Neg', m[1][0]), m[0][0]]]
    else:
        def cof(i, j):  # cofactor C_ij
            r = [k for k in range(3) if k != i]
            c = [k for k in range(3) if k != j]
            minor = sub(mul(m[r[0]][c[0]], m[r[1]][c[1]]), mul(m[r[0]][c[1]], m[r[1]][c[0]]))
            return minor if (i + j) % 2 == 0 else g.op('Neg', minor)
        cofs = [[cof(i, j) for j in range(3)] for i in range(3)]
        det = g.op('Add', g.op('Add', mul(m[0][0], cofs[0][0]), mul(m[0][1], cofs[0][1])),
                   mul(m[0][2], cofs[0][2]))
        adj = [[cofs[j][i] for j in range(3)] for i in range(3)]  # transpose
    rows = [g.op('Concat', *adj[i], axis_i=-1) for i in range(n)]
    return g.op('Div', g.op('Concat', *rows, axis_i=-2), det)


def _inv_symbolic(g, x):
    return _inverse_symbolic(g, x)


def _inv_ex_symbolic(g, x, check_errors):
    inv = _inverse_symbolic(g, x)
    # info (..., ) = 0: the geometry checks that read it run at export time, on the example
    shape = g.op('Shape', x)
    batch = g.op('Slice', shape, g.op('Constant', value_t=torch.tensor([0])),
                 g.op('Constant', value_t=torch.tensor([-2])))
    info = g.op('ConstantOfShape', batch, value_t=torch.tensor([0], dtype=torch.int32))
    return inv, info


def _unflatten_symbolic(g, x, dim, sizes):
    """``aten::unflatten`` with the split axis resolved at export time.

    torch 2.1's own symbolic computes the axis in the graph, so ONNX shape inference cannot
    tell the rank of the result; the exporter then keeps the traced (static) shape, and every
    later ``x.shape[0]`` becomes a constant: the batch axis would silently be fixed. Here the
    head and tail of the shape are static slices, so the batch stays a symbolic dimension.
    """
    from torch.onnx import symbolic_helper as sh

    rank = sh._get_tensor_rank(x)
    axis = sh._maybe_get_const(dim, 'i')
    if rank is None or not isinstance(axis, int):
        raise ValueError('the ONNX export needs unflatten with a known rank and a constant dim')
    axis = axis % rank
    shape = g.op('Shape', x)
    const = (lambda v: g.op('Constant', value_t=torch.tensor(v, dtype=torch.int64)))
    parts = []
    if axis > 0:
        parts.append(g.op('Slice', shape, const([0]), const([axis])))
    parts.append(sizes)
    if axis + 1 < rank:
        parts.append(g.op('Slice', shape, const([axis + 1]), const([rank])))
    return g.op('Reshape', x, g.op('Concat', *parts, axis_i=0))


@contextlib.contextmanager
def small_inverse_symbolics(opset: int = OPSET) -> Iterator[None]:
    """The export-time symbolics of the models' export, torch's own restored after:

    * ``aten::linalg_inv`` / ``aten::linalg_inv_ex`` of 2x2 and 3x3 matrices (the camera
      geometry) as standard operators (the adjugate over the determinant);
    * ``aten::unflatten`` that keeps the batch axis dynamic (:func:`_unflatten_symbolic`).
    """
    from torch.onnx import register_custom_op_symbolic, unregister_custom_op_symbolic

    table = {'aten::linalg_inv': _inv_symbolic, 'aten::linalg_inv_ex': _inv_ex_symbolic,
             'aten::unflatten': _unflatten_symbolic}
    for name, fn in table.items():
        register_custom_op_symbolic(name, fn, opset)
    try:
        yield
    finally:
        for name in table:
            unregister_custom_op_symbolic(name, opset)


# ------------------------------------------------------------------------------- export

def _float64_sites(g) -> Iterator[tuple[str, Any]]:
    """Every float64 of graph ``g`` and its subgraphs: ``('type', tensor_type)`` of inputs,
    outputs and value infos, ``('tensor', TensorProto)`` of initializers and tensor attributes
    (``Constant``, ``ConstantOfShape``), ``('dtype', AttributeProto)`` of ``to`` / ``dtype``
    attributes (``Cast`` and friends)."""
    from onnx import AttributeProto, TensorProto

    dbl = TensorProto.DOUBLE
    for vi in [*g.input, *g.output, *g.value_info]:
        if vi.type.tensor_type.elem_type == dbl:
            yield 'type', vi.type.tensor_type
    for t in g.initializer:
        if t.data_type == dbl:
            yield 'tensor', t
    for node in g.node:
        for a in node.attribute:
            if a.type == AttributeProto.TENSOR and a.t.data_type == dbl:
                yield 'tensor', a.t
            elif a.type == AttributeProto.INT and a.name in ('to', 'dtype') and a.i == dbl:
                yield 'dtype', a
            elif a.type == AttributeProto.GRAPH:
                yield from _float64_sites(a.g)
            elif a.type == AttributeProto.GRAPHS:
                for sub in a.graphs:
                    yield from _float64_sites(sub)


def float64_to_float32(proto):
    """``proto`` (an ``onnx.ModelProto``) with every float64 of :func:`_float64_sites` made
    float32, in place; returns ``proto``.

    TensorRT has no float64 tensors, and the exported geometry runs in float64 (the view
    transformers combine the camera matrices in double); after this pass it runs in float32
    and the matrices are float32 inputs."""
    from onnx import TensorProto, numpy_helper

    for kind, site in list(_float64_sites(proto.graph)):
        if kind == 'type':
            site.elem_type = TensorProto.FLOAT
        elif kind == 'dtype':
            site.i = TensorProto.FLOAT
        else:
            site.CopyFrom(numpy_helper.from_array(
                numpy_helper.to_array(site).astype(np.float32), site.name))
    return proto


def has_float64(proto) -> bool:
    """Whether the graph (subgraphs included) has any float64 tensor, constant or cast."""
    return next(_float64_sites(proto.graph), None) is not None


def export_onnx(model: nn.Module, inputs: Sequence[Tensor], path: str | Path,
                splat: str = 'custom', dynamic_batch: bool = True,
                metadata: dict[str, Any] | None = None, check: bool = True,
                float32: bool = False) -> Path:
    """Export ``model`` (a built segmentor or BEVDet detector) to ``path``.

    Args:
        model: the model (its weights as they are; eval mode is set).
        inputs: example ``(imgs, lidar2img, img_aug_matrix, lidar_aug_matrix)``
            (:func:`inputs_from_batch`).
        path: the ``.onnx`` file to write.
        splat: ``'custom'``: the splat is one ``gaussian_lss::RasterizeBEVGaussians`` node
            (``gaussianlss_ops.onnx``); ``'standard'``: standard ONNX operators only
            (``gaussianlss_ops.onnx_lowering``; needs ``blend='sum'``).
        dynamic_batch: batch axis dynamic (else fixed at the example's).
        metadata: extra entries for the file's ``gaussianlss`` metadata (JSON).
        check: run ``onnx.checker.check_model`` on the result.
        float32: no float64 anywhere (:func:`float64_to_float32`): the camera matrices are
            float32 inputs and the geometry runs in float32, for runtimes without float64
            (TensorRT). PyTorch eager keeps float64; on the tiny set the outputs still
            agree with it to about 2e-6, as the default export's do (docs/deployment.md).

    Returns:
        The path. The file's metadata (``metadata_props['gaussianlss']``, :func:`read_metadata`)
        names the model kind, the inputs, the outputs and the splat mode.
    """
    import onnx

    from gaussianlss_ops import onnx as ops_onnx

    kind = model_kind(model)
    check_splat_mode(model, splat)
    wrapper = export_module(model)
    inputs = tuple(inputs)
    if len(inputs) != len(INPUT_NAMES):
        raise ValueError(f'inputs must be {INPUT_NAMES}, got {len(inputs)} tensors')
    with torch.no_grad():
        wrapper(*inputs)  # fills output_names (and checks the inputs eagerly)
    names = list(wrapper.output_names)
    dynamic = {}
    if dynamic_batch:
        dynamic = {k: {0: 'batch'} for k in INPUT_NAMES}
        dynamic.update({k: {0: 'batch'} for k in names})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ops_onnx.register_symbolic(OPSET)
    import warnings
    with torch.no_grad(), small_inverse_symbolics(OPSET), warnings.catch_warnings():
        # the traced geometry checks and retained-Gaussian counts are Python values
        warnings.simplefilter('ignore', torch.jit.TracerWarning)
        torch.onnx.export(wrapper, inputs, str(path), opset_version=OPSET,
                          input_names=list(INPUT_NAMES), output_names=names,
                          dynamic_axes=dynamic or None, do_constant_folding=True)
    proto = onnx.load(str(path))
    if splat == 'standard':
        proto = ops_onnx.lower_to_standard_ops(proto)
    if float32:
        proto = float64_to_float32(proto)
    meta = dict(kind=kind, inputs=list(INPUT_NAMES), outputs=names, splat=splat,
                dynamic_batch=bool(dynamic_batch), opset=OPSET, float32=bool(float32),
                blend=getattr(model.view_transform, 'blend', None), **(metadata or {}))
    del proto.metadata_props[:]
    proto.metadata_props.add(key=METADATA_KEY, value=json.dumps(meta))
    onnx.save(proto, str(path))
    if check:
        onnx.checker.check_model(str(path))
    return path


def read_metadata(model_or_path: Any) -> dict[str, Any]:
    """The ``gaussianlss`` metadata of an exported file (or ``onnx.ModelProto``)."""
    import onnx

    proto = model_or_path if isinstance(model_or_path, onnx.ModelProto) else \
        onnx.load(str(model_or_path), load_external_data=False)
    for prop in proto.metadata_props:
        if prop.key == METADATA_KEY:
            return json.loads(prop.value)
    raise ValueError(f'{model_or_path} has no {METADATA_KEY!r} metadata: not a file of '
                     'tools/deployment/export_onnx.py')
