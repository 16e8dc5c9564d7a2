r"""The splat node in standard ONNX operators only (``blend='sum'``): no custom op at all.

:func:`lower_to_standard_ops` rewrites every ``gaussian_lss::RasterizeBEVGaussians`` node of
an ONNX model (``gaussianlss_ops.onnx``) whose ``blend`` is ``"sum"`` into standard operators
(opset >= 16) that compute what the kernels compute, decision for decision:

* per Gaussian, in float32 as the kernels: the conic ``(A, B, C) = (s_yy, -s_xy, s_xx) /
  det``, "positive definite" (``s_xx > 0``, ``s_yy > 0``, ``det > 0`` and finite, conic
  finite) and ``o > 0``, ``lambda_max``, the radius ``r = ceil(3 sqrt(lambda_max))``, and the
  footprint box per axis exactly as the CPU kernel's ``footprint_range`` (in double,
  ``[ceil(m - r - 0.5) - 1, floor(m + r - 0.5) + 1]`` clipped to the grid, one pixel wider
  than the exact box on each side); its widths ``(w_x, w_y)`` and ``s = max(w_x, w_y)``;
* the Gaussians sorted by ``s`` (descending, ``TopK``), so the ones that reach an offset
  ring ``m`` are a prefix, of length ``cnt[m] = #{s > m}`` (a histogram of ``s`` by
  ``ScatterElements(reduction='add')`` and a reverse exclusive ``CumSum``);
* a ``Loop`` over the window offsets ``(j, k)``, ring by ring (offset ``t`` is ring
  ``m = floor(sqrt(t))``, ``j, k <= m``), for ``S^2`` offsets, ``S = max_i s_i``: the trip
  count is computed from the data, so **no Gaussian is ever truncated**, however wide (``S`` is
  at most the grid's larger side, as the box is clipped to the grid). Each step takes the
  prefix of the Gaussians that reach the ring (a ``Slice``), the pixel ``(lo_x + j, lo_y + k)``
  of each, ``d = p + 0.5 - mu``, the kernels' tests (inside the box ``|d_x|, |d_y| <= r``,
  ``o g >= 1/255``) and ``alpha = min(0.99, o g)`` with the kernels' evaluation order of
  ``-0.5 (A d_x d_x + 2 B d_x d_y + C d_y d_y)``, keeps the composited pairs (``Compress``) and
  adds ``alpha f`` into the (B H W, C) image with ``ScatterElements(reduction='add')`` (its
  index: the pixel row repeated over the C channels). Not ``ScatterND``: the spec adds
  duplicate indices in order, but ONNX Runtime's CPU ScatterND splits the index rows over
  its intra-op threads, and the additions of rows that share a pixel race (lost updates:
  up to 2 % of a BEV scale's range at the paper's 224x480 model on 2 threads;
  microsoft/onnxruntime#18048, #23396).

Memory: every tensor of a step has at most N rows (N x C for the features of the kept
pairs), never N x K^2 x C. Time: ``S^2`` loop steps over prefixes; in total about the number
of (Gaussian, footprint pixel) pairs, like the kernel, plus a fixed cost per step. Alpha
blending (``blend='alpha'``) needs each pixel's Gaussians in opacity order with the
transmittance stop, which scatter-adds cannot express: such a node is refused
(:class:`ValueError`).
"""
from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from .onnx import DOMAIN, OP_TYPE, THRESHOLDS

__all__ = ['lower_to_standard_ops', 'lower_node', 'MIN_OPSET']

#: ScatterElements with reduction='add' needs opset 16
MIN_OPSET = 16


class _Builder:
    """Nodes of one expansion, with unique value names."""

    _ids = itertools.count()

    def __init__(self, prefix: str) -> None:
        from onnx import helper

        self.h = helper
        self.prefix = f'{prefix}/glss_std{next(self._ids)}'
        self.nodes: list = []
        self.k = 0

    def name(self, hint: str) -> str:
        self.k += 1
        return f'{self.prefix}/{hint}_{self.k}'

    def op(self, op_type: str, *inputs: str, out: str | None = None, n_out: int = 1,
           **attrs) -> Any:
        outs = [out or self.name(op_type)] if n_out == 1 else \
            [self.name(f'{op_type}{i}') for i in range(n_out)]
        self.nodes.append(self.h.make_node(op_type, list(inputs), outs,
                                           name=self.name(op_type + '_node'), **attrs))
        return outs[0] if n_out == 1 else outs

    def const(self, value: Any, dtype: Any) -> str:
        from onnx import numpy_helper

        arr = np.asarray(value, dtype=dtype)
        out = self.name('c')
        self.nodes.append(self.h.make_node('Constant', [], [out], name=self.name('Constant'),
                                           value=numpy_helper.from_array(arr, out)))
        return out


def _attributes(node) -> dict[str, Any]:
    from onnx import helper

    out = {}
    for a in node.attribute:
        v = helper.get_attribute_value(a)
        out[a.name] = v.decode() if isinstance(v, bytes) else v
    return out


def lower_node(node, graph_name: str = '') -> list:
    """The standard-operator nodes that replace one ``RasterizeBEVGaussians`` node (same
    input and output names). Raises ValueError for ``blend='alpha'`` or bad attributes."""
    from onnx import TensorProto, helper

    attrs = _attributes(node)
    blend = attrs.get('blend', 'alpha')
    if blend != 'sum':
        raise ValueError(
            f"node {node.name!r}: the standard-operator lowering of {DOMAIN}::{OP_TYPE} needs "
            f"blend='sum'; this node has blend={blend!r} (alpha compositing sorts each pixel's "
            f"Gaussians and stops at T < 1e-4, which scatter-adds cannot express). Keep the "
            f"custom node (export with --splat custom) or use a blend='sum' model")
    for key, value in THRESHOLDS.items():
        if key in attrs and abs(float(attrs[key]) - value) > 1e-6 * value:
            raise ValueError(f'node {node.name!r}: attribute {key} = {attrs[key]}, the op '
                             f'fixes it at {value}')
    try:
        c, b0, h, w = (int(attrs[k]) for k in ('channels', 'batch_size', 'height', 'width'))
    except KeyError as err:
        raise ValueError(f'node {node.name!r} lacks the attribute {err}') from err
    ins = list(node.input)
    means, covs, feats, opac, bids = ins[:5]
    batch = ins[5] if len(ins) > 5 and ins[5] else None
    bd = _Builder(node.name or graph_name or 'rasterize')
    f32, f64, i64 = np.float32, np.float64, np.int64
    cf = lambda v: bd.const(v, f32)  # noqa: E731
    ci = lambda v: bd.const(v, i64)  # noqa: E731
    op = bd.op

    def col(x, i):
        return op('Gather', x, ci(i), axis=1)

    def finite(x):
        return op('Not', op('Or', op('IsNaN', x), op('IsInf', x)))

    def all_of(*xs):
        out = xs[0]
        for x in xs[1:]:
            out = op('And', out, x)
        return out

    # -- per Gaussian: conic, validity, radius, footprint box (the CPU kernel's preprocess)
    mx, my = col(means, 0), col(means, 1)
    sxx, sxy, syy = col(covs, 0), col(covs, 1), col(covs, 2)
    det = op('Sub', op('Mul', sxx, syy), op('Mul', sxy, sxy))
    zero_f = cf(0.0)
    ca = op('Div', syy, det)
    cb = op('Div', op('Neg', sxy), det)
    cc = op('Div', sxx, det)
    valid = all_of(op('Greater', sxx, zero_f), op('Greater', syy, zero_f),
                   op('Greater', det, zero_f), finite(det), op('Greater', opac, zero_f),
                   finite(ca), finite(cb), finite(cc))
    dd = op('Sub', sxx, syy)
    lam = op('Add', op('Mul', cf(0.5), op('Add', sxx, syy)),
             op('Sqrt', op('Add', op('Mul', cf(0.25), op('Mul', dd, dd)), op('Mul', sxy, sxy))))
    radius = op('Ceil', op('Mul', cf(THRESHOLDS['footprint_sigmas']), op('Sqrt', lam)))
    radius = op('Where', valid, radius, zero_f)  # no NaN radius downstream

    def box(m, n):
        """(lo, width) int64 of footprint_range's box (one pixel wider, clipped to [0, n))."""
        md = op('Cast', m, to=TensorProto.DOUBLE)
        rd = op('Cast', radius, to=TensorProto.DOUBLE)
        half, one = bd.const(0.5, f64), bd.const(1.0, f64)
        lo = op('Sub', op('Ceil', op('Sub', op('Sub', md, rd), half)), one)
        hi = op('Add', op('Floor', op('Sub', op('Add', md, rd), half)), one)
        lo = op('Clip', lo, bd.const(0.0, f64), bd.const(float(n), f64))
        hi = op('Clip', hi, bd.const(-1.0, f64), bd.const(float(n - 1), f64))
        lo_i = op('Cast', lo, to=TensorProto.INT64)
        width = op('Sub', op('Cast', hi, to=TensorProto.INT64), lo_i)
        width = op('Max', op('Add', width, ci(1)), ci(0))
        return lo_i, op('Where', valid, width, ci(0))

    lox, wx = box(mx, w)
    loy, wy = box(my, h)
    span = op('Max', wx, wy)  # the offset rings a Gaussian reaches: 0 .. span - 1

    # -- sort by span (descending): the Gaussians reaching ring m are a prefix
    n_all = op('Shape', span)
    _, order = op('TopK', span, n_all, n_out=2, axis=0, largest=1, sorted=1)
    srt = {name: op('Gather', x, order, axis=0) for name, x in (
        ('mx', mx), ('my', my), ('a', ca), ('b', cb), ('c', cc), ('o', opac), ('r', radius),
        ('lox', lox), ('loy', loy), ('wx', wx), ('wy', wy), ('bid', bids), ('f', feats))}
    # S = max span (0 without Gaussians), cnt[m] = #{span > m} for m in [0, S]
    s_max = op('ReduceMax', op('Concat', span, ci([0]), axis=0), keepdims=0)
    s1 = op('Unsqueeze', op('Add', s_max, ci(1)), ci([0]))
    hist = op('ScatterElements', op('ConstantOfShape', s1,
                                    value=helper.make_tensor('z', TensorProto.FLOAT, [1], [0])),
              span, op('Cast', op('Expand', cf(1.0), n_all), to=TensorProto.FLOAT),
              axis=0, reduction='add')
    cnt = op('Cast', op('CumSum', hist, ci(0), exclusive=1, reverse=1), to=TensorProto.INT64)
    trips = op('Mul', s_max, s_max)

    # -- the output buffer (B H W, C)
    if batch is not None:
        bsz = op('Reshape', op('Cast', batch, to=TensorProto.INT64), ci([1]))
    else:
        bsz = ci([b0])
    rows = op('Mul', bsz, ci([h * w]))
    init = op('ConstantOfShape', op('Concat', rows, ci([c]), axis=0),
              value=helper.make_tensor('z', TensorProto.FLOAT, [1], [0.0]))

    # -- the loop body: one window offset (j, k) for the Gaussians that reach its ring
    outer = bd.nodes
    bd.nodes = []
    it, cond_in, acc_in = bd.name('iter'), bd.name('cond'), bd.name('acc')
    t = it
    m0 = op('Cast', op('Floor', op('Sqrt', op('Cast', t, to=TensorProto.DOUBLE))),
            to=TensorProto.INT64)
    m1 = op('Sub', m0, op('Cast', op('Greater', op('Mul', m0, m0), t), to=TensorProto.INT64))
    mp1 = op('Add', m1, ci(1))
    ring = op('Add', m1, op('Cast', op('LessOrEqual', op('Mul', mp1, mp1), t),
                            to=TensorProto.INT64))
    e = op('Sub', t, op('Mul', ring, ring))  # position in the ring, [0, 2 ring]
    first = op('Less', e, ring)
    j = op('Where', first, e, ring)
    k = op('Where', first, ring, op('Sub', e, ring))
    n_pre = op('Unsqueeze', op('Gather', cnt, ring, axis=0), ci([0]))
    pre = {name: op('Slice', x, ci([0]), n_pre, ci([0])) for name, x in srt.items()
           if name != 'f'}
    cx = op('Add', pre['lox'], j)
    cy = op('Add', pre['loy'], k)
    half = cf(0.5)
    dx = op('Sub', op('Add', op('Cast', cx, to=TensorProto.FLOAT), half), pre['mx'])
    dy = op('Sub', op('Add', op('Cast', cy, to=TensorProto.FLOAT), half), pre['my'])
    quad = op('Add', op('Add', op('Mul', op('Mul', pre['a'], dx), dx),
                        op('Mul', op('Mul', op('Mul', cf(2.0), pre['b']), dx), dy)),
              op('Mul', op('Mul', pre['c'], dy), dy))
    og = op('Mul', pre['o'], op('Exp', op('Mul', cf(-0.5), quad)))
    keep = all_of(op('Less', j, pre['wx']), op('Less', k, pre['wy']),
                  op('LessOrEqual', op('Abs', dx), pre['r']),
                  op('LessOrEqual', op('Abs', dy), pre['r']),
                  op('GreaterOrEqual', og, cf(THRESHOLDS['min_alpha'])))
    alpha = op('Min', og, cf(THRESHOLDS['max_alpha']))
    pix = op('Add', op('Add', op('Mul', pre['bid'], ci(h * w)), op('Mul', cy, ci(w))), cx)
    pix_k = op('Unsqueeze', op('Compress', pix, keep, axis=0), ci([1]))
    alpha_k = op('Unsqueeze', op('Compress', alpha, keep, axis=0), ci([1]))
    f_k = op('Compress', srt['f'], keep, axis=0)  # the condition covers the prefix only
    upd = op('Mul', f_k, alpha_k)
    # several Gaussians of a step may land on one pixel: ScatterElements, not ScatterND
    # (whose ONNX Runtime kernel races on such rows; see the module docstring)
    acc_out = op('ScatterElements', acc_in, op('Expand', pix_k, op('Shape', upd)), upd,
                 axis=0, reduction='add')
    cond_out = op('Identity', cond_in)
    body = helper.make_graph(
        bd.nodes, bd.name('body'),
        [helper.make_tensor_value_info(it, TensorProto.INT64, []),
         helper.make_tensor_value_info(cond_in, TensorProto.BOOL, []),
         helper.make_tensor_value_info(acc_in, TensorProto.FLOAT, None)],
        [helper.make_tensor_value_info(cond_out, TensorProto.BOOL, []),
         helper.make_tensor_value_info(acc_out, TensorProto.FLOAT, None)])
    bd.nodes = outer
    true = bd.const(True, np.bool_)
    flat = op('Loop', trips, true, init, body=body)
    img = op('Reshape', flat, op('Concat', bsz, ci([h, w, c]), axis=0))
    op('Transpose', img, out=node.output[0], perm=[0, 3, 1, 2])
    return bd.nodes


def lower_to_standard_ops(model, check: bool = True):
    """A copy of ``model`` (``onnx.ModelProto``) with every ``gaussian_lss`` splat node
    replaced by standard operators (``blend='sum'`` nodes only; see the module docstring).

    Raises:
        ValueError: a node with ``blend='alpha'``, or an opset below :data:`MIN_OPSET`.
    """
    import onnx

    out = onnx.ModelProto()
    out.CopyFrom(model)
    default = [o for o in out.opset_import if o.domain in ('', 'ai.onnx')]
    if not default or default[0].version < MIN_OPSET:
        raise ValueError(f'the standard-operator lowering needs opset >= {MIN_OPSET} '
                         f'(ScatterElements with reduction), the model has '
                         f'{default[0].version if default else None}')
    nodes = []
    for node in out.graph.node:
        if node.domain == DOMAIN and node.op_type == OP_TYPE:
            nodes.extend(lower_node(node, out.graph.name))
        elif node.domain == DOMAIN:
            raise ValueError(f'unknown {DOMAIN} node {node.op_type!r}')
        else:
            nodes.append(node)
    del out.graph.node[:]
    out.graph.node.extend(nodes)
    keep = [o for o in out.opset_import if o.domain != DOMAIN]
    del out.opset_import[:]
    out.opset_import.extend(keep)
    if check:
        onnx.checker.check_model(out)
    return out
