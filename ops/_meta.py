"""Abstract (fake-tensor) implementation of ``gaussian_lss::rasterize_bev_gaussians_forward``.

The forward's ``flatten_ids`` and ``row_spans`` outputs (the tile lists and the CPU kernel's row
spans, see :func:`gaussianlss_ops.rasterize_bev_gaussians_with_state`) have data-dependent
lengths (E, and 3 N + 2 R). A C++ Meta kernel cannot create such sizes in torch 2.1, so, as
torchvision does for its ops' meta kernels, the abstract implementation is registered from Python
(``torch._custom_ops.impl_abstract``): under a fake mode with a shape environment each is a
new unbacked SymInt (``ctx.create_unbacked_symint()``); every other output has a static shape.
The backward's Meta kernel stays in C++ (``ops/csrc/meta/``): its shapes do not depend on data.

The argument checks are those of ``ops/csrc/rasterize_bev_gaussians_checks.h`` (the shapes,
dtypes, devices and sizes, with the same messages and error types), so a call that fails on a
device fails the same way while tracing. On plain ``meta`` tensors (no fake mode, no shape
environment: e.g. a model run on the meta device for its output shapes) they cannot be
symbols, and both get the placeholder length 0: meta tensors hold no data, and their one
consumer, the backward op, accepts any length.

A fake mode without a shape environment, or one that does not allow dynamic output shapes
(Dynamo's default, ``torch._dynamo.config.capture_dynamic_output_shape_ops = False``), gets
``DynamicOutputShapeException`` from ``create_unbacked_symint``; Dynamo then runs the op
outside the graph (a graph break), unless that option is set.
"""
from __future__ import annotations

import torch
import torch._custom_ops
from torch import Tensor

__all__ = ['register_abstract_forward', 'TILE']

TILE = 16  # kBinTile (ops/csrc/rasterize_bev_gaussians_constants.h)
_OP = 'rasterize_bev_gaussians_forward (Meta)'
_QUALNAME = 'gaussian_lss::rasterize_bev_gaussians_forward'
_registered = False


def _shape(t: Tensor) -> str:
    sizes = list(t.shape)
    return '(' + ', '.join(str(s) for s in sizes) + (',)' if len(sizes) == 1 else ')')


def _check(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
           batch_ids: Tensor, batch_size: int, height: int, width: int, blend: str) -> None:
    """parse_blend and check_gaussian_inputs of rasterize_bev_gaussians_checks.h."""
    if blend not in ('alpha', 'sum'):
        raise ValueError(f'{_OP}: blend must be "alpha" or "sum", got "{blend}"')
    if features.dim() != 2 or features.shape[1] < 1:
        raise ValueError(f'{_OP}: features must have shape (N, C) with C >= 1, got '
                         f'{_shape(features)}')
    n = features.shape[0]
    for name, t, cols in (('means', means, 2), ('covs', covs, 3), ('opacities', opacities, None),
                          ('batch_ids', batch_ids, None)):
        ok = t.dim() == (1 if cols is None else 2) and t.shape[0] == n and (
            cols is None or t.shape[1] == cols)
        if not ok:
            want = f'({n},)' if cols is None else f'({n}, {cols})'
            raise ValueError(f'{_OP}: {name} must have shape {want} (N = {n} from features), '
                             f'got {_shape(t)}')
    dt = features.dtype
    if dt not in (torch.float32, torch.float64):
        raise TypeError(f'{_OP}: features must be float32 or float64, got {dt}')
    for name, t in (('means', means), ('covs', covs), ('opacities', opacities)):
        if t.dtype != dt:
            raise TypeError(f'{_OP}: {name} must have the dtype of features ({dt}), got '
                            f'{t.dtype}')
    if batch_ids.dtype != torch.int64:
        raise TypeError(f'{_OP}: batch_ids must be int64, got {batch_ids.dtype}')
    for name, t in (('covs', covs), ('features', features), ('opacities', opacities),
                    ('batch_ids', batch_ids)):
        if t.device != means.device:
            raise ValueError(f'{_OP}: {name} must be on the device of means ({means.device}), '
                             f'got {t.device}')
    for name, v in (('batch_size', batch_size), ('height', height), ('width', width)):
        if v < 1:
            raise ValueError(f'{_OP}: {name} must be >= 1, got {v}')


def _forward_abstract(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                      batch_ids: Tensor, batch_size: int, height: int, width: int,
                      blend: str):
    _check(means, covs, features, opacities, batch_ids, batch_size, height, width, blend)
    b, h, w = batch_size, height, width
    try:
        ctx = torch._custom_ops.get_ctx()
    except RuntimeError:  # plain meta tensors: no shape environment to make E a symbol
        ctx = None
    # E >= 2 is torch 2.1's rule for unbacked sizes (an E of 0 or 1 at run time is harmless:
    # the graph only hands flatten_ids on to the backward op, it never branches on E).
    num_pairs = ctx.create_unbacked_symint() if ctx is not None else 0
    num_rows = ctx.create_unbacked_symint() if ctx is not None else 0  # 3 N + 2 R (CPU), 0
    int32 = dict(dtype=torch.int32, device=features.device)
    return (features.new_empty((b, features.shape[1], h, w)), features.new_empty((b, h, w)),
            torch.empty((b, h, w), **int32),
            torch.empty((b, (h + TILE - 1) // TILE, (w + TILE - 1) // TILE), **int32),
            torch.empty((num_pairs,), **int32), torch.empty((num_rows,), **int32))


def register_abstract_forward() -> None:
    """Register the abstract implementation (once; the library must be loaded)."""
    global _registered
    if _registered:
        return
    import torch._custom_op.impl as custom_op_impl
    existing = custom_op_impl.global_registry.get(_QUALNAME)
    if existing is None or not existing._has_impl('abstract'):
        torch._custom_ops.impl_abstract(_QUALNAME)(_forward_abstract)
    _registered = True
