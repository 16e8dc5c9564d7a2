r"""Lift-Splat-Shoot baseline on the same camera geometry and BEV grid as GaussianLSS.

Per feature pixel a conv predicts ``D`` depth logits and a ``C``-dim context ``f``; the
lifted feature of depth bin ``i`` is ``p_i f`` (softmax depth times context, the outer product
of LSS / BEVFusion's ``LSSTransform``) at the point ``X_i = o + d_i r`` of the pixel's ray
(:mod:`..geometry.camera`, the exact inverse of the camera model incl. augmentation). The
points are sum-pooled into the BEV cells that contain them,

.. math::
    \text{out}[b, :, r, c] = \sum_{(n, i, pixel):\ X_i \in \text{cell}(r, c)} p_i f ,

points outside the grid (or outside ``z_range``) are dropped. The pooling is one vectorised
``index_add`` over all (view, bin, pixel) points of the batch, on CPU and GPU alike.
"""
from __future__ import annotations

from typing import Any, Sequence

import torch
from mmdet3d.registry import MODELS
from torch import Tensor

from ..geometry import CameraRays, depth_moments, metric_to_bev_pixels
from ..structures import ViewTransformAux
from .common import ViewTransformBase, make_branch

__all__ = ['LSSBaselineTransform', 'lss_bev_indices']


def lss_bev_indices(points: Tensor, bev_range: Sequence[float], grid_size: Sequence[int],
                    z_range: Sequence[float] | None = None) -> tuple[Tensor, Tensor]:
    """BEV cell of every lifted point.

    A point at continuous BEV pixel ``(u, v)`` (:func:`..geometry.metric_to_bev_pixels`)
    lies in cell ``(floor(v), floor(u))``.

    Args:
        points (Tensor[B, ...,  3]): metres, augmented LiDAR frame.
        bev_range: ``(x_min, y_min, x_max, y_max)``. grid_size: ``(H, W)``.
        z_range: ``(z_min, z_max)`` metres kept (half-open), or None for all heights.

    Returns:
        ``flat`` (Tensor[B, ...] int64): ``b H W + r W + c`` (garbage where invalid) and
        ``valid`` (Tensor[B, ...] bool).
    """
    h, w = int(grid_size[0]), int(grid_size[1])
    uv = metric_to_bev_pixels(points[..., :2], bev_range, grid_size)
    col = torch.floor(uv[..., 0])
    row = torch.floor(uv[..., 1])
    valid = (col >= 0) & (col < w) & (row >= 0) & (row < h) & torch.isfinite(uv).all(-1)
    if z_range is not None:
        valid &= (points[..., 2] >= z_range[0]) & (points[..., 2] < z_range[1])
    b = points.shape[0]
    bidx = torch.arange(b, device=points.device).view(b, *([1] * (points.dim() - 2)))
    flat = bidx * (h * w) + row.clamp(0, h - 1).long() * w + col.clamp(0, w - 1).long()
    return flat, valid


@MODELS.register_module()
class LSSBaselineTransform(ViewTransformBase):
    r"""LSS view transformer (softmax depth x context, sum pooling) for comparison.

    Same call, geometry, depth bins and BEV grid as :class:`.GaussianLSSTransform`. With
    several ``bev_scales`` each scale is pooled and the maps are fused like GaussianLSS's.

    Args:
        in_channels: image feature channels ``C_in``.
        out_channels: context channels ``C`` (= output channels).
        image_size, feature_stride, depth_range, num_depth_bins, bev_range,
        multi_scale_fusion, norm_cfg, init_cfg, bev_layout: as :class:`.GaussianLSSTransform`.
        bev_scales: grid sizes (default ``(200,)``, 0.5 m over +-50 m).
        z_range: ``(z_min, z_max)`` metres of the pooled slab (default (-10, 10), BEVFusion's
            ``zbound``), or None.
        mid_channels: width of the depth/context conv branch (default 256); None for one 1x1
            conv ``C_in -> D + C`` (exactly BEVFusion's ``depthnet``).
        num_res_blocks: bottlenecks in the branch (default 2: with ``mid_channels`` the size
            of one GaussianLSS branch).
        bev_convs: None (default) or odd kernel sizes of convolutions on the pooled BEV map,
            as :class:`.GaussianLSSTransform`'s (shared by the base class).
        ray_embedding, position_embedding: accepted only as None (so a config can swap the
            transformer type); GaussianLSS's embeddings are added to the per-pixel Gaussian
            features, which LSS does not have, so anything else raises a ValueError.

    Call: ``bev, aux = transform(img_feats, cameras)``
    (:meth:`.common.ViewTransformBase.forward`; BEVFusion's call:
    :meth:`.common.ViewTransformBase.forward_bevfusion`). ``aux`` is a
    :class:`..structures.ViewTransformAux` with ``depth_logits`` (with their graph) and,
    detached, ``depth`` (B, N, D, fH, fW) probabilities, ``depth_mean`` (B, N, fH, fW),
    ``num_points`` (all lifted points) and ``num_points_kept`` (those inside the finest grid
    and ``z_range``).
    """

    def __init__(self, in_channels: int, out_channels: int = 64,
                 image_size: Sequence[int] | None = None,
                 feature_stride: float | Sequence[float] | None = None,
                 depth_range: Sequence[float] = (1.0, 61.0), num_depth_bins: int = 64,
                 bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 bev_scales: Sequence[Any] = (200, ),
                 z_range: Sequence[float] | None = (-10.0, 10.0),
                 multi_scale_fusion: str = 'conv', mid_channels: int | None = 256,
                 num_res_blocks: int = 2, norm_cfg: dict | None = None,
                 init_cfg: Any = None, bev_layout: str = 'yx',
                 bev_convs: Sequence[int] | None = None, ray_embedding: dict | None = None,
                 position_embedding: dict | None = None, conv_init: str = 'mmcv') -> None:
        for name, v in (('ray_embedding', ray_embedding),
                        ('position_embedding', position_embedding)):
            if v is not None:
                raise ValueError(f'LSSBaselineTransform does not support {name} (it is '
                                 f'GaussianLSSTransform\'s: added to the per-pixel Gaussian '
                                 f'features, which LSS does not have); remove it or set it to '
                                 f'None, got {v!r}')
        super().__init__(in_channels, out_channels, image_size, feature_stride, depth_range,
                         num_depth_bins, bev_range, bev_scales, multi_scale_fusion, norm_cfg,
                         init_cfg, bev_layout, bev_convs, conv_init)
        if z_range is not None:
            if len(z_range) != 2 or not z_range[1] > z_range[0]:
                raise ValueError(f'z_range must be (z_min, z_max) with z_max > z_min, or None, '
                                 f'got {z_range!r}')
            z_range = (float(z_range[0]), float(z_range[1]))
        self.z_range = z_range
        self.depthnet = make_branch(in_channels, num_depth_bins + out_channels, mid_channels,
                                    num_res_blocks, self.norm_cfg)

    def predict(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Args: x (Tensor[B, N, C_in, fH, fW]).

        Returns:
            ``depth_logits`` (Tensor[B, N, D, fH, fW]) and ``context``
            (Tensor[B, N, C, fH, fW]).
        """
        b, n = x.shape[:2]
        y = self.depthnet(x.flatten(0, 1)).unflatten(0, (b, n))
        return y[:, :, :self.num_depth_bins], y[:, :, self.num_depth_bins:]

    def pool(self, depth_probs: Tensor, context: Tensor, rays: CameraRays
             ) -> tuple[list[Tensor], ViewTransformAux]:
        """Lift ``p_i f`` to the bins' points and sum-pool them per BEV cell and scale.

        Args:
            depth_probs (Tensor[B, N, D, fH, fW]): over ``depth_bins``.
            context (Tensor[B, N, C, fH, fW]).
            rays: the pixels' rays.

        Returns:
            ``maps``: one Tensor[B, C, H_s, W_s] per grid of ``bev_sizes`` (fused by
            ``self.fusion``), and the :class:`..structures.ViewTransformAux` of the lifting
            (detached; :meth:`lift` adds the depth logits).
        """
        b, n, d, f_h, f_w = depth_probs.shape
        c = context.shape[2]
        dtype = torch.float64 if context.dtype == torch.float64 else torch.float32
        probs = depth_probs.to(dtype)
        ctx = context.to(dtype).permute(0, 1, 3, 4, 2).reshape(-1, c)  # (B N fH fW, C)
        pts = rays.points(self.depth_bins)  # (B, N, D, fH, fW, 3)
        # (b, n, i, pixel) -> its pixel's row in ctx
        pix = torch.arange(b * n * f_h * f_w, device=ctx.device).view(b, n, 1, f_h, f_w)
        pix = pix.expand(b, n, d, f_h, f_w)
        maps, kept_finest = [], 0
        for size in self.bev_sizes:  # a handful of scales, not a hot loop
            flat, valid = lss_bev_indices(pts, self.bev_range, size, self.z_range)
            sel = valid.flatten().nonzero().squeeze(1)
            src = probs.flatten().index_select(0, sel).unsqueeze(1) * \
                ctx.index_select(0, pix.flatten().index_select(0, sel))
            out = ctx.new_zeros(b * size[0] * size[1], c).index_add(
                0, flat.flatten().index_select(0, sel), src)
            maps.append(out.view(b, size[0], size[1], c).permute(0, 3, 1, 2).contiguous())
            if size == self.output_size:
                kept_finest = int(sel.numel())
        mean, _ = depth_moments(probs, self.depth_bins)
        aux = ViewTransformAux(depth=probs.detach(), depth_mean=mean.detach(),
                               num_points=int(pts.shape[:-1].numel()),
                               num_points_kept=kept_finest)
        return maps, aux

    def lift(self, x: Tensor, rays: CameraRays) -> tuple[list[Tensor], ViewTransformAux]:
        """The depth/context branch and the pooling: one map per scale and the aux
        (:meth:`.common.ViewTransformBase.lift`; the shared forward fuses the maps).

        Args:
            x (Tensor[B, N, C_in, fH, fW]): image features.
            rays: the rays of their pixels.

        Returns:
            The maps of :meth:`pool` and its aux with ``depth_logits``
            (Tensor[B, N, D, fH, fW], not detached: what a depth loss trains).
        """
        logits, ctx = self.predict(x)
        probs = logits.to(torch.promote_types(logits.dtype, torch.float32)).softmax(2)
        maps, aux = self.pool(probs, ctx, rays)
        aux.depth_logits = logits
        return maps, aux
