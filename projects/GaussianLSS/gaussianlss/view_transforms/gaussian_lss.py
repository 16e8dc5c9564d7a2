r"""GaussianLSS view transformer: per-pixel depth distributions as BEV Gaussians.

Every feature pixel of every view predicts a feature vector, a categorical depth
distribution ``p`` over ``D`` bin centres ``d_1..d_D`` and an opacity. Its ray
``X(d) = o + d r`` (exact inverse of the camera model, :mod:`..geometry.camera`) turns the depth
distribution into 3D points ``X_i = X(d_i)`` with weights ``p_i`` and hence into one Gaussian

.. math::
    \mu = \sum_i p_i X_i, \qquad
    \Sigma = \frac{k^2}{9} \sum_i p_i (X_i - \mu)(X_i - \mu)^T .

Because the ``X_i`` lie on one ray, ``X_i - \mu = (d_i - \bar d) r`` with the depth mean
``\bar d = \sum p_i d_i`` and variance ``\sigma_d^2 = \sum p_i (d_i - \bar d)^2``
(:func:`..geometry.depth_moments`), so

.. math::
    \mu = o + \bar d\, r, \qquad \Sigma = \frac{k^2}{9} \sigma_d^2\, r r^T ,

a rank-one covariance along the ray. The splatting op draws a Gaussian out to 3 standard
deviations, so its footprint spans ``\mu \pm k \sigma`` along the ray (``k`` =
``error_tolerance``, default 0.5). In BEV pixels of a grid with ``S = diag(S_x, S_y)`` pixels
per metre, the 2D Gaussian is ``\mu' = S (\mu_{xy} - (x_{min}, y_{min}))`` and
``\Sigma' = S \Sigma_{xy} S^T + \delta I`` with a small dilation ``\delta`` (default
0.3 px², as 3D Gaussian splatting's low-pass filter), which also makes the rank-one
covariance positive definite. Gaussians with opacity below ``opacity_threshold`` are dropped
before splatting; the rest are splatted with ``gaussianlss_ops.rasterize_bev_gaussians`` at every
scale of ``bev_scales`` and fused (:class:`.common.MultiScaleFusion`).

The paper's ablation "directly predicting a fixed spatial extent instead of modeling the
uncertainty" ("Ablations with Error Tolerance"; Figure 4's red dot at ``k = 1``: 37.0 vs 38.3
IoU) is ``spread='predicted'``: the depth branch has one more output channel ``e`` and the
spread along the ray is ``s = softplus(e)`` metres, a quantity the network regresses, in place
of the distribution's ``\sigma_d``; the mean ``\bar d`` is still the distribution's, so
``\Sigma = (k^2/9) s^2 r r^T`` and the footprint spans ``\bar d \pm k s``.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn

from gaussianlss_ops import rasterize_bev_gaussians
from ..geometry import CameraRays, bev_pixels_per_metre, depth_moments
from ..structures import ViewTransformAux
from .common import ViewTransformBase, make_branch

__all__ = ['GaussianLSSTransform', 'point_set_gaussians', 'ray_gaussians', 'gaussians_to_bev',
           'ray_gaussians_bev', 'embedding_mlp', 'normalise_positions', 'scale_grad',
           'authors_mean_grad_factors']


class _ScaleGrad(torch.autograd.Function):
    """Identity forward; the backward multiplies the incoming gradient by ``scale``."""

    @staticmethod
    def forward(ctx, x: Tensor, scale: Tensor) -> Tensor:  # type: ignore[override]
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        return grad * ctx.scale.to(grad), None


def scale_grad(x: Tensor, scale: Sequence[float]) -> Tensor:
    """``x`` unchanged in the forward (the same values: a view of ``x``); in the backward the
    gradient reaching ``x`` is the incoming one times ``scale`` along the last dimension
    (``scale`` has one entry per entry of that dimension)."""
    if len(scale) != x.shape[-1]:
        raise ValueError(f'scale needs {x.shape[-1]} entries (the last dimension of x), got '
                         f'{len(scale)}')
    return _ScaleGrad.apply(x, torch.tensor([float(v) for v in scale], dtype=x.dtype,
                                            device=x.device))


def authors_mean_grad_factors(grid_size: Sequence[int]) -> tuple[float, float]:
    """The factors the authors' CUDA backward puts on the gradient of the BEV means.

    Their rasterizer (3D Gaussian splatting's, with the projection replaced by the BEV matrix
    in ``forward.cu``) keeps the factor ``d pixel / d NDC`` of the screen-space mean gradient:
    ``ddelx_dx = 0.5 * W`` on x (the column) and ``ddely_dy = 0.5 * H`` on y (the row),
    ``backward.cu`` L270-273 and L356-358 of ``model/diff-gaussian-rasterization/
    cuda_rasterizer/`` in HCIS-Lab/GaussianLSS (and GaussianLSS-3D-Detection), although their
    means are already BEV pixels. For a ``(H, W)`` grid: ``(0.5 * W, 0.5 * H)``, in the op's
    (x = column, y = row) order.
    """
    h, w = grid_size
    return 0.5 * float(w), 0.5 * float(h)


def point_set_gaussians(points: Tensor, weights: Tensor,
                        error_tolerance: float = 0.5) -> tuple[Tensor, Tensor]:
    r"""Gaussian of weighted 3D points (the general definition; a reference).

    ``\mu = \sum_i w_i X_i``, ``\Sigma = (k^2/9) \sum_i w_i (X_i - \mu)(X_i - \mu)^T``.

    Args:
        points (Tensor[..., D, 3]): metres.
        weights (Tensor[..., D]): summing to one over D.
        error_tolerance: ``k``.

    Returns:
        ``mean`` (Tensor[..., 3]) and ``cov`` (Tensor[..., 3, 3]).
    """
    mean = (weights.unsqueeze(-1) * points).sum(-2)
    delta = points - mean.unsqueeze(-2)
    cov = torch.einsum('...d,...di,...dj->...ij', weights, delta, delta)
    return mean, cov * (error_tolerance ** 2 / 9.0)


def ray_gaussians(rays: CameraRays, depth_mean: Tensor, depth_var: Tensor,
                  error_tolerance: float = 0.5) -> tuple[Tensor, Tensor]:
    r"""3D Gaussians of depth distributions along rays: ``\mu = o + \bar d r``,
    ``\Sigma = (k^2/9) \sigma_d^2 r r^T``.

    Args:
        rays: origins (B, N, 3), directions (B, N, fH, fW, 3).
        depth_mean (Tensor[B, N, fH, fW]), depth_var (Tensor[B, N, fH, fW]): metres, metres².
        error_tolerance: ``k``.

    Returns:
        ``mean`` (Tensor[B, N, fH, fW, 3]) and ``cov`` (Tensor[B, N, fH, fW, 3, 3]).
    """
    r = rays.directions
    mean = rays.origins[:, :, None, None] + depth_mean.unsqueeze(-1) * r
    scale = (error_tolerance ** 2 / 9.0) * depth_var
    cov = scale[..., None, None] * r.unsqueeze(-1) * r.unsqueeze(-2)
    return mean, cov


def gaussians_to_bev(mean: Tensor, cov: Tensor, bev_range: Sequence[float],
                     grid_size: Sequence[int], dilation: float = 0.3) -> tuple[Tensor, Tensor]:
    r"""Project 3D Gaussians onto a BEV grid: ``\mu' = S(\mu_{xy} - min)``,
    ``\Sigma' = S \Sigma_{xy} S^T + \delta I``.

    Args:
        mean (Tensor[..., 3]), cov (Tensor[..., 3, 3]): metres, metres².
        bev_range: ``(x_min, y_min, x_max, y_max)``. grid_size: ``(H, W)``.
        dilation: ``\delta``, px² added to the diagonal.

    Returns:
        ``means`` (Tensor[..., 2], pixels, x = column, y = row) and ``covs``
        (Tensor[..., 3], ``(s_xx, s_xy, s_yy)`` px²), the op's layout.
    """
    sx, sy = bev_pixels_per_metre(bev_range, grid_size)
    means = torch.stack([(mean[..., 0] - bev_range[0]) * sx,
                         (mean[..., 1] - bev_range[1]) * sy], dim=-1)
    covs = torch.stack([cov[..., 0, 0] * (sx * sx) + dilation, cov[..., 0, 1] * (sx * sy),
                        cov[..., 1, 1] * (sy * sy) + dilation], dim=-1)
    return means, covs


def ray_gaussians_bev(rays: CameraRays, depth_mean: Tensor, depth_var: Tensor,
                      error_tolerance: float, bev_range: Sequence[float],
                      grid_size: Sequence[int], dilation: float = 0.3
                      ) -> tuple[Tensor, Tensor]:
    """:func:`ray_gaussians` followed by :func:`gaussians_to_bev`, without the 3x3 covariance.

    ``s_xx = c S_x^2 r_x^2 + delta``, ``s_xy = c S_x S_y r_x r_y``, ``s_yy = c S_y^2 r_y^2 +
    delta`` with ``c = (k^2/9) sigma_d^2``.

    Returns:
        ``means`` (Tensor[B, N, fH, fW, 2]) and ``covs`` (Tensor[B, N, fH, fW, 3]), BEV pixels.
    """
    sx, sy = bev_pixels_per_metre(bev_range, grid_size)
    o, r = rays.origins[:, :, None, None], rays.directions
    mx = (o[..., 0] + depth_mean * r[..., 0] - bev_range[0]) * sx
    my = (o[..., 1] + depth_mean * r[..., 1] - bev_range[1]) * sy
    c = (error_tolerance ** 2 / 9.0) * depth_var
    rx, ry = r[..., 0] * sx, r[..., 1] * sy
    covs = torch.stack([c * rx * rx + dilation, c * rx * ry, c * ry * ry + dilation], dim=-1)
    return torch.stack([mx, my], dim=-1), covs


def embedding_mlp(out_channels: int, hidden_channels: int) -> nn.Sequential:
    """3-vector -> ``out_channels`` embedding: Linear(3, hidden) + ReLU + Linear(hidden, out),
    both with biases (the shape of the authors' detector's ray and position embeddings)."""
    return nn.Sequential(nn.Linear(3, hidden_channels), nn.ReLU(inplace=True),
                         nn.Linear(hidden_channels, out_channels))


def normalise_positions(points: Tensor, position_range: Sequence[float]) -> Tensor:
    """Points (Tensor[..., 3], metres) -> ``(p - lo) / (hi - lo)`` per axis, clamped to [0, 1].

    ``position_range`` is ``(x_min, y_min, z_min, x_max, y_max, z_max)`` (mmdet3d's
    ``point_cloud_range`` layout). Points outside it land on the faces of the unit cube (and get
    no gradient along the clamped axes).
    """
    lo = points.new_tensor(position_range[:3])
    hi = points.new_tensor(position_range[3:])
    return ((points - lo) / (hi - lo)).clamp(0.0, 1.0)


@MODELS.register_module()
class GaussianLSSTransform(ViewTransformBase):
    r"""GaussianLSS view transformer (CVPR 2025): depth uncertainty as BEV Gaussians.

    Three parallel conv branches on the image features predict per feature pixel a feature
    (``out_channels``), depth logits over ``num_depth_bins`` bins and an opacity (sigmoid).
    The depth distribution ``p = softmax(logits)`` along the pixel's ray becomes one Gaussian
    (module docstring), dropped if its opacity is below ``opacity_threshold``, else splatted
    with ``gaussianlss_ops.rasterize_bev_gaussians`` at each grid of ``bev_scales``; the renders are
    upsampled to the finest grid and fused (:class:`.common.MultiScaleFusion`; with one scale,
    e.g. ``bev_scales=(200,)``, the render is the output, as in the official code).

    Pixel convention: feature pixel ``(i, j)`` of stride ``s`` is the image point
    ``((j + 0.5) s_x, (i + 0.5) s_y)`` of the augmented image (not the official code's
    ``linspace(0, 1) * size``). BEV frame: augmented LiDAR frame, output column along x, row
    along y (see docs/architecture.md).

    Args:
        in_channels: image feature channels ``C_in``.
        out_channels: feature channels ``C`` of the Gaussians and of the output.
        image_size: ``(H, W)`` input image size in pixels (stride = image / feature size); if
            None, the cameras' ``image_size`` (the metainfo's ``pad_shape``/``img_shape``).
        feature_stride: explicit stride, overrides ``image_size``.
        depth_range: ``(d_min, d_max)`` metres of camera depth (default 1-61).
        num_depth_bins: ``D`` (default 64); the bin centres are used.
        error_tolerance: ``k`` (default 0.5): the footprint spans ``mu +- k sigma``.
        cov_dilation: px² added to the diagonal of every BEV covariance (default 0.3).
        opacity_threshold: Gaussians with opacity below it are not splatted (default 0.01).
        opacity_prior: the opacity every pixel starts at: the opacity branch's last conv gets
            the bias ``log(p / (1 - p))`` at ``init_weights``. None (default, as the authors'
            code) keeps PyTorch's initialisation, whose opacities start near 0.5.
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres (default +-50).
        bev_scales: grid sizes (``n`` for ``n x n``, or ``(H, W)``) over ``bev_range``
            (default ``(50, 100, 200)``: 2 m, 1 m, 0.5 m).
        blend: the op's compositing, ``'alpha'`` (default, as the official code) or ``'sum'``.
        multi_scale_fusion: ``'conv'`` (default; concat + 1x1 conv initialised to the mean) or
            ``'mean'``.
        mid_channels: width of the branches (default 256, the authors' ``interm_c``); None
            for single 1x1 convs.
        num_res_blocks: bottleneck blocks per branch (default 2, as the authors' code).
        branch_conv_bias: whether the first (3x3) conv of the feature, depth and opacity
            branch has a bias before its norm (default ``(False, True, True)``, as the authors'
            modules, so their checkpoints map one to one).
        norm_cfg: norm of the branch conv blocks (default BN).
        init_cfg: mmengine init config.
        bev_layout: ``'yx'`` (default, rows along y) or ``'xy'`` (rows along x, for mmdet3d
            BEVFusion's heads); see :class:`.common.ViewTransformBase`.
        spread: where the spread of each Gaussian along its ray comes from.
            ``'uncertainty'`` (default, the paper's method): the standard deviation
            ``\sigma_d`` of the predicted depth distribution. ``'predicted'`` (the paper's
            ablation "directly predicting a fixed spatial extent instead of modeling the
            uncertainty", Figure 4's red dot): the depth branch gets one extra output channel
            ``e`` and the spread is the regressed extent ``s = softplus(e)`` metres, the same for
            every depth hypothesis of the pixel and unrelated to how peaked the distribution is;
            the mean is still the distribution's mean, the covariance keeps its rank-one shape
            along the ray (``(k^2/9) s^2 r r^T``, footprint ``\bar d \pm k s``), so only the
            source of the spread differs from the default. "Fixed" is read as "not derived
            from the distribution": the figure calls the point "directly predict extent" and
            its caption "directly predicting the extent of the 3D mean", so the extent is
            predicted per pixel, not one constant for all; ``k`` then only rescales ``s``
            (the red dot sits at ``k = 1``). The paper gives no more detail (it
            does not say whether the extent is along the ray or isotropic, nor its activation)
            and the authors' released code has no such option; this is our reading. The
            default builds exactly the modules, parameters and outputs it did before the
            option existed.
        ray_embedding: None (default) or a dict ``dict(hidden_channels=None)``: an MLP
            (:func:`embedding_mlp`; ``hidden_channels`` defaults to ``out_channels // 2``) of
            the unit direction ``r / |r|`` of every feature pixel's ray (augmented BEV frame)
            whose output is added to the pixel's Gaussian feature (the feature branch's output)
            before splatting, as the authors' detector does (their ``ray_embed``; their direction
            ``normalize(X(d_1) - X(d_0))`` is the same unit vector, since ``X(d)`` is affine in
            ``d``).
        position_embedding: None (default) or a dict
            ``dict(hidden_channels=None, position_range=None)``: an MLP of the Gaussian's 3D
            mean ``mu = o + d_bar r`` (through the predicted depth, so it is trained through the
            depth branch as well), normalised per axis by ``position_range``
            (``(x_min, y_min, z_min, x_max, y_max, z_max)`` metres; default ``bev_range``'s x/y
            and z in (-5, 3), the authors' ``pc_range``) and clamped to [0, 1]
            (:func:`normalise_positions`), added to the Gaussian feature like the ray
            embedding (their ``pos_embed``). Both embeddings act after the branches, not on
            their input: the position needs the predicted depth.
        bev_convs: None (default) or odd kernel sizes of convolutions on the fused BEV map,
            ``(7, 3)`` for the authors' detector's post-render stack; see
            :class:`.common.ViewTransformBase`.
        mean_grad: the gradient the BEV means of the Gaussians get from the splatting.
            ``'exact'`` (default): the op's exact derivative (pixel units). ``'authors'``: that
            gradient times ``0.5 * W`` on x (the column) and ``0.5 * H`` on y (the row) of each
            render's ``(H, W)`` grid, as the authors' CUDA backward computes it
            (:func:`authors_mean_grad_factors`; x 100 on a 200 x 200 grid): applied to the
            means right before each render by :func:`scale_grad`, so the forward and the
            gradients of features, opacities and covariances (and what reaches the depth
            branch through the covariances) stay exactly as with ``'exact'``.
        conv_init: ``'mmcv'`` (default) or ``'pytorch'`` (the authors' initialisation of the
            branches, bottlenecks and ``bev_convs``); see :class:`.common.ViewTransformBase`.

    Call: ``bev, aux = transform(img_feats, cameras)``
    (:meth:`.common.ViewTransformBase.forward`; BEVFusion's call:
    :meth:`.common.ViewTransformBase.forward_bevfusion`). ``aux`` is a
    :class:`..structures.ViewTransformAux`: ``depth_logits`` (with their graph), and detached
    ``opacity``, ``depth``, ``depth_mean``, ``depth_var`` (the variance along the ray the
    Gaussians were built from: the distribution's, or ``s^2`` with ``spread='predicted'``),
    the retained-Gaussian counts; with ``spread='predicted'`` also ``depth_extent`` (``s``,
    metres) and ``depth_var_distribution`` (the distribution's variance, not used for
    splatting).
    """

    SPREADS = ('uncertainty', 'predicted')
    MEAN_GRADS = ('exact', 'authors')

    def __init__(self, in_channels: int, out_channels: int = 128,
                 image_size: Sequence[int] | None = None,
                 feature_stride: float | Sequence[float] | None = None,
                 depth_range: Sequence[float] = (1.0, 61.0), num_depth_bins: int = 64,
                 error_tolerance: float = 0.5, cov_dilation: float = 0.3,
                 opacity_threshold: float = 0.01, opacity_prior: float | None = None,
                 bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 bev_scales: Sequence[Any] = (50, 100, 200), blend: str = 'alpha',
                 multi_scale_fusion: str = 'conv', mid_channels: int | None = 256,
                 num_res_blocks: int = 2,
                 branch_conv_bias: Sequence[bool] = (False, True, True),
                 norm_cfg: dict | None = None,
                 init_cfg: Any = None, bev_layout: str = 'yx',
                 spread: str = 'uncertainty', ray_embedding: dict | None = None,
                 position_embedding: dict | None = None,
                 bev_convs: Sequence[int] | None = None, mean_grad: str = 'exact',
                 conv_init: str = 'mmcv') -> None:
        if mean_grad not in self.MEAN_GRADS:
            raise ValueError(f"mean_grad must be one of {self.MEAN_GRADS} ('exact': the "
                             f"op's derivative; 'authors': x 0.5 W / 0.5 H per render, as "
                             f"the authors' CUDA backward), got {mean_grad!r}")
        if spread not in self.SPREADS:
            raise ValueError(f"spread must be one of {self.SPREADS} ('uncertainty': the depth "
                             f"distribution's standard deviation, the paper's method; "
                             f"'predicted': a regressed extent along the ray, the paper's "
                             f"ablation), got {spread!r}")
        super().__init__(in_channels, out_channels, image_size, feature_stride, depth_range,
                         num_depth_bins, bev_range, bev_scales, multi_scale_fusion, norm_cfg,
                         init_cfg, bev_layout, bev_convs, conv_init)
        if not error_tolerance > 0:
            raise ValueError(f'error_tolerance (k) must be > 0, got {error_tolerance}')
        if not cov_dilation > 0:
            raise ValueError(f'cov_dilation must be > 0 px² (it makes the rank-one BEV '
                             f'covariance positive definite), got {cov_dilation}')
        if not 0.0 <= opacity_threshold < 1.0:
            raise ValueError(f'opacity_threshold must be in [0, 1), got {opacity_threshold}')
        if opacity_prior is not None and not 0.0 < opacity_prior < 1.0:
            raise ValueError(f'opacity_prior must be in (0, 1) or None, got {opacity_prior}')
        if blend not in ('alpha', 'sum'):
            raise ValueError(f"blend must be 'alpha' or 'sum', got {blend!r}")
        self.error_tolerance = float(error_tolerance)
        self.cov_dilation = float(cov_dilation)
        self.opacity_threshold = float(opacity_threshold)
        self.opacity_prior = None if opacity_prior is None else float(opacity_prior)
        self.blend = blend
        self.spread = spread
        self.mean_grad = mean_grad
        if len(branch_conv_bias) != 3:
            raise ValueError(f'branch_conv_bias must be 3 booleans (feature, depth, opacity '
                             f'branch), got {branch_conv_bias!r}')
        args = (mid_channels, num_res_blocks, self.norm_cfg)
        bias_f, bias_d, bias_o = (bool(b) for b in branch_conv_bias)
        self.feat_branch = make_branch(in_channels, out_channels, *args, conv_bias=bias_f)
        # 'predicted': one more channel, the raw extent (after the D logits)
        depth_out = num_depth_bins + (1 if spread == 'predicted' else 0)
        self.depth_branch = make_branch(in_channels, depth_out, *args, conv_bias=bias_d)
        self.opacity_branch = make_branch(in_channels, 1, *args, conv_bias=bias_o)
        # None: nothing registered, so the default keeps its parameters
        ray = self._embedding_options('ray_embedding', ray_embedding, ('hidden_channels', ))
        pos = self._embedding_options('position_embedding', position_embedding,
                                      ('hidden_channels', 'position_range'))
        self.ray_embed = None if ray is None else \
            embedding_mlp(out_channels, ray['hidden_channels'])
        self.pos_embed = None
        self.position_range = None
        if pos is not None:
            rng = pos.get('position_range')
            if rng is None:
                rng = (self.bev_range[0], self.bev_range[1], -5.0,
                       self.bev_range[2], self.bev_range[3], 3.0)
            if len(rng) != 6 or not all(float(rng[i + 3]) > float(rng[i]) for i in range(3)):
                raise ValueError(f'position_embedding position_range must be (x_min, y_min, '
                                 f'z_min, x_max, y_max, z_max) metres with max > min, got '
                                 f'{rng!r}')
            self.position_range = tuple(float(v) for v in rng)
            self.pos_embed = embedding_mlp(out_channels, pos['hidden_channels'])

    def init_weights(self) -> None:
        super().init_weights()
        if self.opacity_prior is not None:
            last = self.opacity_branch[-1] if isinstance(self.opacity_branch, nn.Sequential) \
                else self.opacity_branch
            nn.init.constant_(last.bias, math.log(self.opacity_prior / (1 - self.opacity_prior)))

    def _embedding_options(self, name: str, cfg: dict | None,
                           keys: tuple[str, ...]) -> dict | None:
        """Check a ``ray_embedding`` / ``position_embedding`` dict and fill its defaults."""
        if cfg is None:
            return None
        if not isinstance(cfg, dict):
            raise ValueError(f'{name} must be None or a dict with keys {keys} (e.g. dict() '
                             f'for the defaults), got {cfg!r}')
        unknown = set(cfg) - set(keys)
        if unknown:
            raise ValueError(f'{name} has unknown keys {sorted(unknown)}; allowed: {keys}')
        out = dict(cfg)
        hidden = out.get('hidden_channels')
        if hidden is None:
            hidden = max(self.out_channels // 2, 1)
        if isinstance(hidden, bool) or not isinstance(hidden, int) or hidden < 1:
            raise ValueError(f'{name} hidden_channels must be an int >= 1 or None '
                             f'(out_channels // 2), got {hidden!r}')
        out['hidden_channels'] = hidden
        return out

    def embed(self, features: Tensor, depth_probs: Tensor, rays: CameraRays) -> Tensor:
        """Add the ray and position embeddings (if configured) to the Gaussian features.

        Args:
            features (Tensor[B, N, C, fH, fW]): the feature branch's output.
            depth_probs (Tensor[B, N, D, fH, fW]): depth distributions (for the means).
            rays: the pixels' rays.

        Returns:
            Tensor[B, N, C, fH, fW]: ``features`` (the same tensor without embeddings) plus
            ``ray_embed(r / |r|)`` and ``pos_embed(normalised mu)``.
        """
        if self.ray_embed is None and self.pos_embed is None:
            return features
        emb = None
        if self.ray_embed is not None:
            w = self.ray_embed[0].weight
            emb = self.ray_embed(F.normalize(rays.directions, dim=-1).to(w.dtype))
        if self.pos_embed is not None:
            mean, _ = depth_moments(depth_probs, self.depth_bins)
            dirs = rays.directions.to(mean.dtype)
            pts = rays.origins.to(mean.dtype)[:, :, None, None] + mean.unsqueeze(-1) * dirs
            w = self.pos_embed[0].weight
            pos = self.pos_embed(normalise_positions(pts, self.position_range).to(w.dtype))
            emb = pos if emb is None else emb + pos
        return features + emb.permute(0, 1, 4, 2, 3).to(features.dtype)

    def predict(self, x: Tensor) -> tuple[Tensor, ...]:
        """Run the three branches.

        Args:
            x (Tensor[B, N, C_in, fH, fW]): image features.

        Returns:
            ``features`` (Tensor[B, N, C, fH, fW]), ``depth_logits`` (Tensor[B, N, D, fH, fW]),
            ``opacity`` (Tensor[B, N, fH, fW], in (0, 1)); with ``spread='predicted'`` a fourth,
            ``extent`` (Tensor[B, N, fH, fW], metres, > 0: softplus of the depth branch's last
            channel).
        """
        b, n = x.shape[:2]
        flat = x.flatten(0, 1)
        feats = self.feat_branch(flat)
        logits = self.depth_branch(flat)
        opacity = self.opacity_branch(flat).sigmoid()
        if self.spread == 'uncertainty':
            return (feats.unflatten(0, (b, n)), logits.unflatten(0, (b, n)),
                    opacity.unflatten(0, (b, n)).squeeze(2))
        d = self.depth_bins.numel()
        extent = F.softplus(logits[:, d])
        return (feats.unflatten(0, (b, n)), logits[:, :d].unflatten(0, (b, n)),
                opacity.unflatten(0, (b, n)).squeeze(2), extent.unflatten(0, (b, n)))

    def splat(self, features: Tensor, depth_probs: Tensor, opacity: Tensor,
              rays: CameraRays, extent: Tensor | None = None
              ) -> tuple[list[Tensor], ViewTransformAux]:
        """Gaussians from the predictions, splatted at every scale.

        Args:
            features (Tensor[B, N, C, fH, fW]): per-pixel features.
            depth_probs (Tensor[B, N, D, fH, fW]): depth distributions over ``depth_bins``.
            opacity (Tensor[B, N, fH, fW]): in [0, 1].
            rays: the pixels' rays (:func:`..geometry.camera_rays`).
            extent (Tensor[B, N, fH, fW]): metres, the spread along the ray; required with
                ``spread='predicted'`` (it replaces the distribution's standard deviation),
                not accepted otherwise.

        Returns:
            ``maps``: one render Tensor[B, C, H_s, W_s] per grid of ``bev_sizes`` (fused by
            ``self.fusion``), and the :class:`..structures.ViewTransformAux` of the Gaussians
            (detached; :meth:`lift` adds the depth logits).
        """
        b, n, c, f_h, f_w = features.shape
        # the op runs in float32/64; under autocast the branches may hand us half precision
        dtype = torch.float64 if features.dtype == torch.float64 else torch.float32
        probs = depth_probs.to(dtype)
        mean, var = depth_moments(probs, self.depth_bins)
        dist_var = None
        if self.spread == 'predicted':
            if extent is None or extent.shape != mean.shape:
                raise ValueError(f"spread='predicted' needs extent of shape "
                                 f"{tuple(mean.shape)} (B, N, fH, fW), got "
                                 f"{None if extent is None else tuple(extent.shape)}")
            dist_var, var = var, extent.to(dtype).square()  # the distribution's is unused
        elif extent is not None:
            raise ValueError("extent is only used with spread='predicted'; with "
                             "spread='uncertainty' the spread is the depth distribution's")
        rays = CameraRays(rays.origins.to(dtype), rays.directions.to(dtype))
        opac = opacity.to(dtype)

        keep = (opac > self.opacity_threshold).flatten()
        idx = keep.nonzero().squeeze(1)
        feats = features.to(dtype).permute(0, 1, 3, 4, 2).reshape(-1, c).index_select(0, idx)
        opac_k = opac.flatten().index_select(0, idx)
        batch_ids = torch.div(idx, n * f_h * f_w, rounding_mode='floor')
        maps = []
        for size in self.bev_sizes:  # a handful of scales, not a hot loop
            means, covs = ray_gaussians_bev(rays, mean, var, self.error_tolerance,
                                            self.bev_range, size, self.cov_dilation)
            means = means.reshape(-1, 2).index_select(0, idx).contiguous()
            if self.mean_grad == 'authors':
                means = scale_grad(means, authors_mean_grad_factors(size))
            maps.append(rasterize_bev_gaussians(
                means,
                covs.reshape(-1, 3).index_select(0, idx).contiguous(),
                feats.contiguous(), opac_k.contiguous(), batch_ids, b, size[0], size[1],
                self.blend))

        total = keep.numel()
        retained = int(idx.numel())
        aux = ViewTransformAux(
            opacity=opac.detach(), depth_mean=mean.detach(), depth_var=var.detach(),
            depth=probs.detach(), num_gaussians=total, num_gaussians_retained=retained,
            num_gaussians_retained_per_sample=keep.view(b, -1).sum(1).detach(),
            retained_fraction=retained / max(total, 1))
        if dist_var is not None:
            aux.depth_extent = var.sqrt().detach()
            aux.depth_var_distribution = dist_var.detach()
        return maps, aux

    def lift(self, x: Tensor, rays: CameraRays) -> tuple[list[Tensor], ViewTransformAux]:
        """The branches, the embeddings and the splatting: one render per scale and the aux
        (:meth:`.common.ViewTransformBase.lift`; the shared forward fuses the renders).

        Args:
            x (Tensor[B, N, C_in, fH, fW]): image features.
            rays: the rays of their pixels.

        Returns:
            The renders of :meth:`splat` and its aux with ``depth_logits``
            (Tensor[B, N, D, fH, fW], not detached: what a depth loss trains).
        """
        feats, logits, opacity, *extent = self.predict(x)
        probs = logits.to(torch.promote_types(logits.dtype, torch.float32)).softmax(2)
        feats = self.embed(feats, probs, rays)
        maps, aux = self.splat(feats, probs, opacity, rays, *extent)
        aux.depth_logits = logits
        return maps, aux
