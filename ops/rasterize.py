"""Differentiable splatting of 2D Gaussians onto a BEV grid
(``gaussianlss_ops.rasterize_bev_gaussians``)."""
from __future__ import annotations

import torch
from torch import Tensor

from ._extension import ensure_loaded

__all__ = ['rasterize_bev_gaussians', 'rasterize_bev_gaussians_with_state']


def _check_arguments(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                     batch_ids: Tensor, batch_size: int, height: int, width: int,
                     blend: str) -> None:
    """What only Python can check: that tensors are tensors, ints are ints, blend a str.

    Everything else (shapes, dtypes, devices, sizes >= 1, blend value, and the values:
    batch-id range, finite means and covs, opacities in [0, 1]) is checked once, in C++
    (``ops/csrc/rasterize_bev_gaussians_checks.h``), by the kernel of the device that runs
    and by the Meta kernel while tracing (shapes and dtypes only), with ValueError /
    TypeError as here. The values are checked by the kernels as they read them (on CUDA in
    the binning's preprocessing, reported with the one read-back the binning makes anyway),
    so no check here waits for the device.
    """
    for name, t in (('means', means), ('covs', covs), ('features', features),
                    ('opacities', opacities), ('batch_ids', batch_ids)):
        if not isinstance(t, Tensor):
            raise TypeError(f'{name} must be a torch.Tensor, got {type(t).__name__}')
    for name, v in (('batch_size', batch_size), ('height', height), ('width', width)):
        if torch.jit.is_tracing() and isinstance(v, Tensor) and v.dim() == 0 \
                and not v.is_floating_point():
            continue  # a traced shape (x.shape[0] while tracing is a 0-dim tensor)
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f'{name} must be an int, got {v!r}')
    if not isinstance(blend, str):
        raise TypeError(f'blend must be a str, got {blend!r}')


def rasterize_bev_gaussians_with_state(
        means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor, batch_ids: Tensor,
        batch_size: int, height: int, width: int,
        blend: str = 'alpha') -> tuple[Tensor, Tensor, Tensor]:
    """:func:`rasterize_bev_gaussians` that also returns the op's per-pixel state.

    Returns:
        ``(out, final_T, n_contrib)``: the (B, C, H, W) image; (B, H, W) transmittance left
        after the last composited Gaussian (ones for ``"sum"``); (B, H, W) int32: 1 + the
        position, in the list of the pixel's tile (below), of the last Gaussian composited
        there (0 when none was).

    The op itself (``torch.ops.gaussian_lss.rasterize_bev_gaussians_forward``) returns two
    more outputs, its tile binning (and the CPU kernel's row spans), which autograd saves and
    hands to the backward op (as
    gsplat hands on ``isect_offsets`` / ``flatten_ids``); both backends produce them with
    this meaning:

    * ``tile_offsets`` (B, ceil(H / 16), ceil(W / 16)) int32: the pixels are binned in 16 x 16
      tiles, numbered row-major over (sample, tile row, tile column); tile ``t``'s list is
      ``flatten_ids[off[t]:off[t + 1]]`` with ``off = tile_offsets.flatten()`` (``E`` for the
      end of the last tile): offsets start at 0 and never decrease;
    * ``flatten_ids`` (E,) int32: the lists one after the other, each the indices (into the
      N Gaussians) of the Gaussians that may reach a pixel of the tile, in compositing order
      (by descending opacity, ties lower index first, for ``"alpha"``; by index for
      ``"sum"``). E depends on the data, and on the backend: the CPU kernel lists only the
      tiles that a Gaussian's 1/255 cut reaches, the CUDA kernels every tile of its
      footprint's bounding box (so ``n_contrib`` positions differ between backends too);
    * ``row_spans`` (3 N + 2 R,) int32: the CPU kernel's candidate pixels, so that its
      backward need not redo the per-Gaussian preprocessing: ``row_spans[3 i:3 i + 3]`` is
      ``(r0, r1, s)`` for Gaussian ``i``, the first and last pixel row where its 1/255 cut can
      pass (``r0 > r1``: it reaches no pixel) and the index of row ``r0``'s span; row ``r``'s
      span is the pair at ``3 N + 2 (s + r - r0)``, the first and last column that can pass
      there. The CUDA kernels test the footprint per pixel and return it empty.

    ``rasterize_bev_gaussians_backward`` takes them as its optional last arguments
    ``tile_offsets`` / ``flatten_ids`` / ``row_spans``; without them it bins again from the
    inputs (the same lists, so the same gradients).
    """
    _check_arguments(means, covs, features, opacities, batch_ids, batch_size, height, width,
                     blend)
    ensure_loaded()
    if torch.onnx.is_in_onnx_export():
        # one custom node, its batch size dynamic when traced (gaussianlss_ops.onnx)
        from .onnx import export_forward
        return export_forward(means, covs, features, opacities, batch_ids, batch_size, height,
                              width, blend)
    # The op's tile lists and row spans (for the backward) stay with autograd.
    return torch.ops.gaussian_lss.rasterize_bev_gaussians_forward(
        means, covs, features, opacities, batch_ids, batch_size, height, width, blend)[:3]


def rasterize_bev_gaussians(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                            batch_ids: Tensor, batch_size: int, height: int, width: int,
                            blend: str = 'alpha') -> Tensor:
    r"""Splats 2D Gaussians with features onto a batch of BEV grids (differentiable).

    Gaussian :math:`i` has mean :math:`\mu_i` and covariance
    :math:`\Sigma_i = [[s_{xx}, s_{xy}], [s_{xy}, s_{yy}]]` in BEV pixel units, with x the
    column and y the row: pixel ``(r, c)`` covers :math:`[c, c+1) \times [r, r+1)`, so its
    centre is :math:`p = (c + 0.5, r + 0.5)`.

    .. note::
        **Weights.** With :math:`d = p - \mu_i` and the conic
        :math:`\Sigma_i^{-1} = (A, B, C)`,

        .. math::
            g_i(p) = \exp\!\big(-\tfrac12 (A d_x^2 + 2 B d_x d_y + C d_y^2)\big), \qquad
            \alpha_i(p) = \min(0.99,\ o_i\, g_i(p)).

        :math:`i` reaches only pixels with :math:`|p - \mu_i|_\infty \le
        \lceil 3\sqrt{\lambda_{\max}(\Sigma_i)}\rceil` and is skipped where
        :math:`o_i g_i(p) < 1/255` (or is NaN: a power that overflows far from a very thin
        Gaussian). A Gaussian whose covariance is not positive definite in the inputs' dtype
        (:math:`s_{xx} \le 0`, :math:`s_{yy} \le 0`, or the determinant or an entry of the
        conic not positive / not finite: in float32 variances beyond about 1e19 px^2 or a
        determinant near the underflow) contributes nothing and gets zero gradient; so does
        one with :math:`o_i = 0`.

    .. note::
        **Input contract.** ``means`` and ``covs`` must be finite and ``opacities`` in
        [0, 1] (0 and 1 included; NaN is not in it); ``batch_ids`` in ``[0, batch_size)``.
        Otherwise the call raises ``ValueError`` naming the tensor, the first offending
        Gaussian and its value (``opacities must lie in [0, 1], got opacities[5] = 1.5``),
        forward and backward, on every device: there is no meaningful footprint for a NaN
        mean, and silently dropping or clamping would hide the bug upstream. ``features``
        may hold NaN / Inf: like in any linear op they propagate, into exactly the pixels
        where that Gaussian is composited (and from there into gradients). A non-finite
        incoming gradient propagates into the input gradients (so AMP loss scalers see the
        overflow); it is never an error.

    .. note::
        **Autocast.** Inside ``torch.autocast`` (CPU or CUDA) float16 / bfloat16 inputs are
        cast to float32 and the result is float32; float64 inputs are left alone.

    .. note::
        **Blending.** ``"alpha"`` composites each sample's Gaussians front to back in order
        of descending opacity (ties: lower index first), as 3D Gaussian splatting does:

        .. math::
            \text{out}(p) = \sum_i f_i\, \alpha_i\, T_i, \qquad T_1 = 1,\
            T_{i+1} = T_i (1 - \alpha_i),

        stopping before the first Gaussian that would make :math:`T < 10^{-4}`. ``"sum"`` is
        :math:`\text{out}(p) = \sum_i f_i\, \alpha_i` (order-free, no stop).

    .. note::
        **Gradients** are the exact derivatives with every branch held fixed: none through the
        footprint, the 1/255 cut or the :math:`T < 10^{-4}` stop, and none to :math:`o_i` or
        :math:`g_i` where :math:`o_i g_i > 0.99` (clamped). Means get pixel-unit gradients;
        ``d/d s_xy`` treats :math:`s_{xy}` as the one parameter in both off-diagonal entries.
        No gradient for ``batch_ids``; double backward is not supported.

    Args:
        means (Tensor[N, 2]): Gaussian centres (x = column, y = row), BEV pixels.
        covs (Tensor[N, 3]): covariances ``(s_xx, s_xy, s_yy)``, pixel^2, used as given.
        features (Tensor[N, C]): per-Gaussian features, any ``C >= 1``.
        opacities (Tensor[N]): opacities in [0, 1] (outside: an error, never clamped).
        batch_ids (Tensor[N], int64): sample of each Gaussian, in ``[0, batch_size)``.
        batch_size (int): number of output samples B.
        height (int): grid rows H. width (int): grid columns W.
        blend (str): ``"alpha"`` (default) or ``"sum"``.

    Returns:
        Tensor[B, C, H, W] of the inputs' dtype (float32 or float64; float32 under autocast)
        on their device. Samples without Gaussians are zeros.

    Raises:
        ValueError: a shape, size, blend or value outside the contract above (the message
            names the argument). TypeError: a wrong dtype.

    Example:
        >>> bev = rasterize_bev_gaussians(means, covs, feats, opac, batch_ids, 2, 200, 200)
    """
    return rasterize_bev_gaussians_with_state(means, covs, features, opacities, batch_ids,
                                              batch_size, height, width, blend)[0]
