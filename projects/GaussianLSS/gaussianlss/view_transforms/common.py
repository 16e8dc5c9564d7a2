"""What both view transformers share: the forward, inputs, conv branches, BEV scales, fusion.

The contract of every view transformer of the plugin (:class:`ViewTransformBase`)::

    bev, aux = view_transform(img_feats, cameras)   # a ViewTransformResult

with ``img_feats`` (Tensor[B, N, C_in, fH, fW]), ``cameras`` the batch's
:class:`..structures.CameraInputs` and the result a :class:`..structures.ViewTransformResult`:
the BEV map and a :class:`..structures.ViewTransformAux` (depth distribution, opacity,
counts, the depth logits for the depth loss). :meth:`ViewTransformBase.forward` is shared:
it checks the inputs, builds the rays of the feature pixels, lets the subclass lift the
features to one BEV map per scale (:meth:`ViewTransformBase.lift`, the one step that
differs), fuses the scales, runs the optional ``bev_convs`` and lays the grid out.

mmdet3d BEVFusion (upstream's ``BEVFusion``, and ``GaussianLSSBEVFusionCamera``, which runs
upstream's ``extract_img_feat``) calls its view transformer as::

    view_transform(img_feats, points, lidar2image, camera_intrinsics, camera2lidar,
                   img_aug_matrix, lidar_aug_matrix, metas)

and expects the BEV alone. That call, recognised by its eight positional arguments, goes to
the one adapter, :meth:`ViewTransformBase.forward_bevfusion`: it builds the ``CameraInputs``
from the tensors (:meth:`..structures.CameraInputs.from_tensors`) and returns the ``bev`` of
the same forward.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from mmcv.cnn import ConvModule
from mmengine.model import BaseModule
from torch import Tensor, nn

from ..geometry import CameraRays, camera_rays, resolve_feature_stride
from ..structures import CameraInputs, ViewTransformAux, ViewTransformResult, metainfo_dicts
from ..weight_init import check_conv_init, reset_convs_to_pytorch_default

__all__ = ['ViewTransformBase', 'Bottleneck', 'make_branch', 'make_bev_convs', 'MultiScaleFusion',
           'bilinear_matrix', 'depth_bin_centers', 'parse_bev_scales']


def depth_bin_centers(depth_range: Sequence[float], num_bins: int) -> Tensor:
    """Centres of ``num_bins`` equal depth bins over ``[d_min, d_max]``.

    ``d_k = d_min + (k + 0.5) (d_max - d_min) / D`` metres (default 1-61 m, 64 bins:
    1.46875, 2.40625, ..., 60.53125), the bins of the official GaussianLSS code.

    Returns:
        Tensor[D] float32, metres.
    """
    if len(depth_range) != 2 or not 0 < float(depth_range[0]) < float(depth_range[1]):
        raise ValueError(f'depth_range must be (d_min, d_max) with 0 < d_min < d_max metres, '
                         f'got {depth_range!r}')
    if isinstance(num_bins, bool) or not isinstance(num_bins, int) or num_bins < 1:
        raise ValueError(f'num_depth_bins must be an int >= 1, got {num_bins!r}')
    d0, d1 = float(depth_range[0]), float(depth_range[1])
    width = (d1 - d0) / num_bins
    return (d0 + (torch.arange(num_bins, dtype=torch.float64) + 0.5) * width).float()


def parse_bev_scales(bev_scales: Sequence[Any]) -> tuple[tuple[int, int], ...]:
    """``bev_scales`` entries -> ``(H, W)`` grid sizes.

    An int ``n`` is an ``n x n`` grid over ``bev_range``; a pair is ``(H, W)``.
    """
    if isinstance(bev_scales, (int, np.integer)):
        bev_scales = (bev_scales, )
    if len(bev_scales) == 0:
        raise ValueError('bev_scales must name at least one grid size')
    sizes = []
    for s in bev_scales:
        if isinstance(s, (int, np.integer)) and not isinstance(s, bool):
            hw = (int(s), int(s))
        elif isinstance(s, (tuple, list)) and len(s) == 2:
            hw = (int(s[0]), int(s[1]))
        else:
            raise ValueError(f'bev_scales entries must be an int n (n x n grid) or (H, W), '
                             f'got {s!r} in {bev_scales!r}')
        if min(hw) < 1:
            raise ValueError(f'bev_scales entries must be >= 1 pixel, got {s!r}')
        sizes.append(hw)
    if len(set(sizes)) != len(sizes):
        raise ValueError(f'bev_scales has duplicate grid sizes: {bev_scales!r}')
    return tuple(sizes)


class Bottleneck(nn.Module):
    """ResNet bottleneck (1x1 reduce to C/4, 3x3, 1x1 expand, identity shortcut)."""

    def __init__(self, channels: int, norm_cfg: dict) -> None:
        super().__init__()
        mid = max(channels // 4, 1)
        self.conv1 = ConvModule(channels, mid, 1, norm_cfg=norm_cfg, act_cfg=dict(type='ReLU'))
        self.conv2 = ConvModule(mid, mid, 3, padding=1, norm_cfg=norm_cfg,
                                act_cfg=dict(type='ReLU'))
        self.conv3 = ConvModule(mid, channels, 1, norm_cfg=norm_cfg, act_cfg=None)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(x + self.conv3(self.conv2(self.conv1(x))))


def make_branch(in_channels: int, out_channels: int, mid_channels: int | None,
                num_res_blocks: int, norm_cfg: dict, conv_bias: bool = False) -> nn.Module:
    """A prediction branch on the image features.

    ``mid_channels=None``: one 1x1 conv (BEVFusion's ``depthnet``). Otherwise
    3x3 conv + norm + ReLU to ``mid_channels``, ``num_res_blocks`` bottlenecks, 1x1 conv to
    ``out_channels`` (the structure of the official GaussianLSS branches). ``conv_bias`` gives
    the 3x3 conv a bias although a norm follows (the authors' depth and opacity branches have
    one: it changes no output, since the norm subtracts the mean, but it is a parameter of
    their checkpoints).
    """
    if mid_channels is None:
        if num_res_blocks:
            raise ValueError('num_res_blocks needs mid_channels (the bottlenecks run on '
                             'mid_channels), got mid_channels=None')
        return nn.Conv2d(in_channels, out_channels, 1)
    layers: list[nn.Module] = [ConvModule(in_channels, mid_channels, 3, padding=1,
                                          bias=True if conv_bias else 'auto',
                                          norm_cfg=norm_cfg, act_cfg=dict(type='ReLU'))]
    layers += [Bottleneck(mid_channels, norm_cfg) for _ in range(int(num_res_blocks))]
    layers.append(nn.Conv2d(mid_channels, out_channels, 1))
    return nn.Sequential(*layers)


def make_bev_convs(channels: int, kernel_sizes: Sequence[int], norm_cfg: dict) -> nn.Module:
    """A stack of stride-1 ``channels -> channels`` convolutions on the BEV map.

    One conv per entry of ``kernel_sizes`` (odd, "same" padding, no bias); every conv but the
    last is followed by the norm and a ReLU, the last one is a plain conv. ``(7, 3)`` is the
    stack the authors' detector runs on its render: 7x7 conv + BN + ReLU, then a 3x3 conv.
    """
    if isinstance(kernel_sizes, (int, np.integer)) or not isinstance(kernel_sizes, (tuple, list)) \
            or len(kernel_sizes) == 0:
        raise ValueError(f'bev_convs must be None or a non-empty tuple of odd kernel sizes, '
                         f'e.g. (7, 3) (the authors\' detector), got {kernel_sizes!r}')
    for k in kernel_sizes:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 or k % 2 == 0:
            raise ValueError(f'bev_convs kernel sizes must be odd ints >= 1 (stride 1, same '
                             f'padding keeps the grid), got {k!r} in {kernel_sizes!r}')
    ks = [int(k) for k in kernel_sizes]
    layers: list[nn.Module] = [
        ConvModule(channels, channels, k, padding=k // 2, bias=False, norm_cfg=norm_cfg,
                   act_cfg=dict(type='ReLU')) for k in ks[:-1]]
    layers.append(nn.Conv2d(channels, channels, ks[-1], padding=ks[-1] // 2, bias=False))
    return nn.Sequential(*layers)


def bilinear_matrix(n_out: int, n_in: int) -> Tensor:
    """The (n_out, n_in) matrix of 1D linear interpolation with ``align_corners=False``.

    Output sample ``i`` reads the input at ``max(0, (i + 0.5) n_in / n_out - 0.5)`` (clamped at
    the last sample), as ``F.interpolate(mode='bilinear', align_corners=False)`` does, so
    ``A_h @ X @ A_w^T`` equals that interpolation of a map ``X``.
    """
    dst = torch.arange(n_out, dtype=torch.float64)
    src = ((dst + 0.5) * (n_in / n_out) - 0.5).clamp(min=0.0)
    i0 = src.floor().long().clamp(max=n_in - 1)
    i1 = (i0 + 1).clamp(max=n_in - 1)
    w1 = src - i0
    m = torch.zeros(n_out, n_in, dtype=torch.float64)
    m.index_put_((dst.long(), i0), 1.0 - w1, accumulate=True)
    m.index_put_((dst.long(), i1), w1, accumulate=True)
    return m.float()


class MultiScaleFusion(nn.Module):
    r"""Fuse BEV maps rendered at several resolutions into the finest grid.

    Each map ``m_s`` is brought to the finest ``(H, W)`` by bilinear upsampling ``U_s``
    (``align_corners=False``: pixel centres map onto pixel centres of grids that cover the same
    metric range), then

    * ``'conv'``: ``out = sum_s U_s(W_s m_s) + b`` with a per-scale channel mixing ``W_s``
      (C x C) and one bias. This is exactly a 1x1 conv ``S*C -> C`` on the concatenated
      upsampled maps (the 1x1 conv acts on channels, the upsampling on space; both are linear,
      so they commute), but each ``W_s`` runs at its own scale's resolution. Initialised to the
      mean of the scales (``W_s = I / S``, ``b = 0``), so training starts from the average and
      learns how to weight the scales per channel.
    * ``'mean'``: ``out = mean_s U_s(m_s)`` (no parameters).

    ``U_s`` is computed as two small matmuls with :func:`bilinear_matrix` (the same numbers as
    ``F.interpolate``, 2-3x faster on CPU). With one scale the map is returned unchanged (the
    official code's single 200 x 200 render).

    Args:
        channels: C. sizes: the ``(H_s, W_s)`` of the scales. mode: ``'conv'`` or ``'mean'``.
    """

    def __init__(self, channels: int, sizes: Sequence[tuple[int, int]],
                 mode: str = 'conv') -> None:
        super().__init__()
        if mode not in ('conv', 'mean'):
            raise ValueError(f"multi_scale_fusion must be 'conv' or 'mean', got {mode!r}")
        self.mode = mode
        self.sizes = tuple((int(h), int(w)) for h, w in sizes)
        self.num_scales = len(self.sizes)
        self.channels = channels
        self.out_size = max(self.sizes, key=lambda hw: hw[0] * hw[1])
        h, w = self.out_size
        for s, (hs, ws) in enumerate(self.sizes):
            self.register_buffer(f'_up_h{s}', bilinear_matrix(h, hs), persistent=False)
            self.register_buffer(f'_up_w{s}', bilinear_matrix(w, ws), persistent=False)
        if mode == 'conv' and self.num_scales > 1:
            self.weight = nn.Parameter(torch.empty(self.num_scales, channels, channels))
            self.bias = nn.Parameter(torch.empty(channels))
        else:
            self.weight = None
            self.bias = None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        if self.weight is None:
            return
        with torch.no_grad():
            self.weight.copy_(torch.eye(self.channels).expand_as(self.weight) / self.num_scales)
            self.bias.zero_()

    def upsample(self, x: Tensor, s: int) -> Tensor:
        """Bilinear upsampling of scale ``s``'s map (B, C, H_s, W_s) to the finest grid."""
        if tuple(x.shape[-2:]) == self.out_size:
            return x
        if tuple(x.shape[-2:]) != self.sizes[s]:
            raise ValueError(f'scale {s} map has size {tuple(x.shape[-2:])}, expected '
                             f'{self.sizes[s]}')
        up_h = getattr(self, f'_up_h{s}').to(x.dtype)
        up_w = getattr(self, f'_up_w{s}').to(x.dtype)
        return up_h @ (x @ up_w.transpose(0, 1))

    def forward(self, maps: Sequence[Tensor]) -> Tensor:
        """Args: maps: one (B, C, H_s, W_s) tensor per scale, in the order of ``sizes``.

        Returns: Tensor[B, C, H, W] on the finest grid."""
        if len(maps) != self.num_scales:
            raise ValueError(f'MultiScaleFusion was built for {self.num_scales} scales, got '
                             f'{len(maps)} maps')
        if self.num_scales == 1:
            return maps[0]
        out = None
        for s, m in enumerate(maps):
            if self.weight is not None:
                m = torch.einsum('oc,bchw->bohw', self.weight[s].to(m.dtype), m)
            y = self.upsample(m, s)
            out = y if out is None else out + y
        if self.weight is None:
            return out / self.num_scales
        return out + self.bias.to(out.dtype).view(1, -1, 1, 1)


class ViewTransformBase(BaseModule):
    """The shared forward, configuration and input handling of the view transformers.

    ``forward(img_feats, cameras) -> ViewTransformResult(bev, aux)``; a subclass implements
    :meth:`lift` (image features and rays -> one BEV map per scale of ``bev_scales`` and the
    aux) and its own branches. mmdet3d BEVFusion's eight-argument call goes to
    :meth:`forward_bevfusion` (the BEV alone).

    Args:
        in_channels: channels ``C_in`` of the image features.
        out_channels: channels ``C`` of the lifted features and of the BEV output.
        image_size: ``(H, W)`` of the network input images, pixels (sets the feature stride
            ``image_size / feature_size``); if None, the cameras' ``image_size``
            (:meth:`..structures.CameraInputs.from_metainfo`: ``pad_shape`` or ``img_shape``).
        feature_stride: explicit stride (number or ``(s_y, s_x)``), overrides ``image_size``.
        depth_range: ``(d_min, d_max)`` camera depths in metres.
        num_depth_bins: number ``D`` of depth bins (their centres are used).
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres in the augmented LiDAR frame.
        bev_scales: grid sizes over ``bev_range``: ints ``n`` (``n x n``) or ``(H, W)``. The
            output has the largest one.
        multi_scale_fusion: ``'conv'`` or ``'mean'``, see :class:`MultiScaleFusion`.
        norm_cfg: normalisation of the branches' conv blocks.
        init_cfg: mmengine initialisation config.
        bev_layout: axis order of the output grid. ``'yx'`` (default): rows along y, columns
            along x — this project's BEV frame and mmdet3d ``CenterHead``'s. ``'xy'``: rows
            along x, the layout mmdet3d BEVFusion's ``LSSTransform`` returns and its heads
            (``TransFusionHead``) expect; the output is the ``'yx'`` grid transposed. On a
            square grid a wrong choice raises nothing and mirrors the scene about x = y.
        bev_convs: None (default: the fused map is the output) or odd kernel sizes of
            ``out_channels -> out_channels`` convolutions run on the fused BEV map
            (:func:`make_bev_convs`; ``(7, 3)``: the authors' detector's post-render
            7x7 conv + BN + ReLU + 3x3 conv, no biases). They use ``norm_cfg``.
        conv_init: ``'mmcv'`` (default: ConvModule's Kaiming fan-out for the conv blocks) or
            ``'pytorch'``: every convolution (branches, bottlenecks, ``bev_convs``) reset to
            PyTorch's default in ``init_weights``, as the authors' plain layers
            (:mod:`..weight_init`).
    """

    def __init__(self, in_channels: int, out_channels: int,
                 image_size: Sequence[int] | None = None,
                 feature_stride: float | Sequence[float] | None = None,
                 depth_range: Sequence[float] = (1.0, 61.0), num_depth_bins: int = 64,
                 bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 bev_scales: Sequence[Any] = (200, ), multi_scale_fusion: str = 'conv',
                 norm_cfg: dict | None = None, init_cfg: Any = None,
                 bev_layout: str = 'yx', bev_convs: Sequence[int] | None = None,
                 conv_init: str = 'mmcv') -> None:
        super().__init__(init_cfg=init_cfg)
        self.conv_init = check_conv_init(conv_init, init_cfg, type(self).__name__)
        if bev_layout not in ('yx', 'xy'):
            raise ValueError(f"bev_layout must be 'yx' (rows along y, this project's and "
                             f"CenterHead's layout) or 'xy' (rows along x, BEVFusion's), got "
                             f'{bev_layout!r}')
        self.bev_layout = bev_layout
        for name, v in (('in_channels', in_channels), ('out_channels', out_channels)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f'{name} must be an int >= 1, got {v!r}')
        self.in_channels = in_channels
        self.out_channels = out_channels
        if image_size is not None:
            if len(image_size) != 2 or min(image_size) < 1:
                raise ValueError(f'image_size must be (H, W) pixels, got {image_size!r}')
            image_size = (int(image_size[0]), int(image_size[1]))
        self.image_size = image_size
        if feature_stride is not None:
            resolve_feature_stride((1, 1), None, feature_stride)  # validates
        self.feature_stride = feature_stride
        # bin centres, metres (validates depth_range and num_depth_bins)
        self.register_buffer('depth_bins', depth_bin_centers(depth_range, num_depth_bins),
                             persistent=False)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        self.num_depth_bins = num_depth_bins
        if len(bev_range) != 4 or not (bev_range[2] > bev_range[0]
                                       and bev_range[3] > bev_range[1]):
            raise ValueError(f'bev_range must be (x_min, y_min, x_max, y_max) with max > min, '
                             f'got {bev_range!r}')
        self.bev_range = tuple(float(v) for v in bev_range)
        self.bev_sizes = parse_bev_scales(bev_scales)
        self.output_size = max(self.bev_sizes, key=lambda hw: hw[0] * hw[1])
        self.norm_cfg = dict(type='BN') if norm_cfg is None else norm_cfg
        self.fusion = MultiScaleFusion(out_channels, self.bev_sizes, multi_scale_fusion)
        # None: no module is registered, so the default has the parameters it always had
        self.bev_convs = None if bev_convs is None else \
            make_bev_convs(out_channels, bev_convs, self.norm_cfg)

    # ---------------------------------------------------------------- the forward
    def forward(self, img_feats: Tensor, cameras: CameraInputs,
                *bevfusion_args: Any) -> ViewTransformResult | Tensor:
        """Lift multi-view image features to a BEV feature map.

        Args:
            img_feats (Tensor[B, N, C_in, fH, fW]): image features.
            cameras: the batch's :class:`..structures.CameraInputs` (B samples of N views;
                from the data samples with :meth:`..structures.CameraInputs.from_metainfo`).
                Their ``image_size`` sets the feature stride when neither ``image_size`` nor
                ``feature_stride`` is configured.
            bevfusion_args: empty. mmdet3d BEVFusion's call ``(img_feats, points,
                lidar2image, camera_intrinsics, camera2lidar, img_aug_matrix,
                lidar_aug_matrix, metas)``, eight positional arguments with something other
                than a ``CameraInputs`` second, is handed to :meth:`forward_bevfusion` and
                returns the BEV tensor alone, as upstream expects.

        Returns:
            :class:`..structures.ViewTransformResult`: ``bev`` (Tensor[B, out_channels, H, W],
            the finest grid of ``bev_scales``; (B, C, W, H) with ``bev_layout='xy'``) and
            ``aux`` (:class:`..structures.ViewTransformAux`, its ``depth_logits`` with their
            graph).

        Raises:
            TypeError: ``cameras`` is not a ``CameraInputs`` and the call is not BEVFusion's.
        """
        if not isinstance(cameras, CameraInputs) or bevfusion_args:
            if isinstance(cameras, CameraInputs) or len(bevfusion_args) != 6:
                raise TypeError(
                    f'{type(self).__name__} takes (img_feats, cameras: CameraInputs) (cameras '
                    f'e.g. CameraInputs.from_metainfo(metas, num_views, device)), or mmdet3d '
                    f"BEVFusion's eight positional arguments (img_feats, points, lidar2image, "
                    f'camera_intrinsics, camera2lidar, img_aug_matrix, lidar_aug_matrix, '
                    f'metas); got a {type(cameras).__name__} and {len(bevfusion_args)} more')
            return self.forward_bevfusion(img_feats, cameras, *bevfusion_args)
        x, rays = self.prepare_inputs(img_feats, cameras)
        maps, aux = self.lift(x, rays)
        bev = self.post_render(self.fusion(maps))
        return ViewTransformResult(self.to_output_layout(bev), aux)

    def lift(self, x: Tensor, rays: CameraRays) -> tuple[list[Tensor], ViewTransformAux]:
        """The subclass's step: features and rays -> per-scale BEV maps and the aux.

        Args:
            x (Tensor[B, N, C_in, fH, fW]): the checked image features.
            rays: the rays of their pixels (float32, :meth:`rays`).

        Returns:
            One Tensor[B, out_channels, H_s, W_s] per grid of ``bev_sizes`` (in that order,
            rows along y) and the :class:`..structures.ViewTransformAux` of the forward
            (``depth_logits`` not detached).
        """
        raise NotImplementedError(f'{type(self).__name__} must implement lift(x, rays)')

    def forward_bevfusion(self, img_feats: Tensor, points: Any = None,
                          lidar2image: Tensor | None = None,
                          camera_intrinsics: Tensor | None = None,
                          camera2lidar: Tensor | None = None,
                          img_aug_matrix: Tensor | None = None,
                          lidar_aug_matrix: Tensor | None = None,
                          metas: Any = None) -> Tensor:
        """mmdet3d BEVFusion's ``view_transform`` call: the BEV map alone.

        The cameras are built from the tensors (:meth:`..structures.CameraInputs.from_tensors`:
        the matrices are converted to float64 there, whatever their dtype; float32 matrices
        arrive rounded, so pass float64 where you can), or from ``metas``
        (:meth:`..structures.CameraInputs.from_metainfo`) when neither ``lidar2image`` nor
        ``camera_intrinsics`` is given; the rest is :meth:`forward`.

        Args:
            img_feats (Tensor[B, N, C_in, fH, fW]): image features.
            points: unused (BEVFusion passes the LiDAR points).
            lidar2image (Tensor[B, N, 4, 4]): ``cam2img @ lidar2cam``; None: from
                ``camera_intrinsics`` + ``camera2lidar``.
            camera_intrinsics (Tensor[B, N, 4, 4]): ``cam2img``, used only without
                ``lidar2image``.
            camera2lidar (Tensor[B, N, 4, 4]): used only without ``lidar2image``.
            img_aug_matrix (Tensor[B, N, 4, 4]): image augmentation (BEVFusion layout),
                required.
            lidar_aug_matrix (Tensor[B, 4, 4]): BEV augmentation; None: the identity.
            metas (list[dict]): per-sample metainfo (or data samples): the input size
                (``pad_shape``/``img_shape``), and the cameras when neither ``lidar2image`` nor
                ``camera_intrinsics`` is given.

        Returns:
            Tensor[B, out_channels, H, W]: the ``bev`` of :meth:`forward`.
        """
        b, n = self._check_features(img_feats)
        if lidar2image is None and camera_intrinsics is None and metas is not None:
            if len(metainfo_dicts(metas)) != b:
                raise ValueError(f'metas has {len(metainfo_dicts(metas))} entries for a batch '
                                 f'of {b}')
            cameras = CameraInputs.from_metainfo(metas, n, img_feats.device)
        else:
            cameras = CameraInputs.from_tensors(b, n, img_feats.device, lidar2image,
                                                camera_intrinsics, camera2lidar,
                                                img_aug_matrix, lidar_aug_matrix, metas)
        return self.forward(img_feats, cameras).bev

    def post_render(self, bev: Tensor) -> Tensor:
        """The ``bev_convs`` on the fused (B, C, H_y, W_x) map (identity without them)."""
        if self.bev_convs is None:
            return bev
        return self.bev_convs(bev)

    def to_output_layout(self, bev: Tensor) -> Tensor:
        """(B, C, H_y, W_x) grid in this project's layout -> the configured ``bev_layout``."""
        return bev.transpose(-1, -2) if self.bev_layout == 'xy' else bev

    def init_weights(self) -> None:
        super().init_weights()
        if self.conv_init == 'pytorch':
            reset_convs_to_pytorch_default(self)
        # an init_cfg covering every conv must not undo the mean initialisation of the fusion
        self.fusion.reset_parameters()

    # ---------------------------------------------------------------- input handling
    def _check_features(self, img_feats: Any) -> tuple[int, int]:
        """``(B, N)`` of checked (B, N, C_in, fH, fW) image features."""
        if not isinstance(img_feats, Tensor) or img_feats.dim() != 5:
            got = tuple(img_feats.shape) if isinstance(img_feats, Tensor) else \
                type(img_feats).__name__
            raise ValueError(f'img_feats must be a Tensor (B, N, C, fH, fW), got {got}')
        b, n, c = img_feats.shape[:3]
        if c != self.in_channels:
            raise ValueError(f'img_feats has {c} channels, in_channels is {self.in_channels}')
        return int(b), int(n)

    def prepare_inputs(self, img_feats: Tensor, cameras: CameraInputs
                       ) -> tuple[Tensor, CameraRays]:
        """The checked features and the rays of their pixels.

        Returns:
            ``x`` (Tensor[B, N, C_in, fH, fW]) and the :class:`CameraRays` of its pixels
            (float32).

        Raises:
            ValueError: features that are not (B, N, C_in, fH, fW), or cameras of another
                batch or number of views.
            TypeError: ``cameras`` is not a :class:`..structures.CameraInputs`.
        """
        b, n = self._check_features(img_feats)
        if not isinstance(cameras, CameraInputs):
            raise TypeError(f'cameras must be a CameraInputs (CameraInputs.from_metainfo('
                            f'metas, num_views, device)), got {type(cameras).__name__}')
        if (cameras.batch_size, cameras.num_views) != (b, n):
            raise ValueError(f'the cameras are for {cameras.batch_size} samples of '
                             f'{cameras.num_views} views, img_feats has {b} of {n}')
        return img_feats, self.rays(img_feats.shape[-2:], cameras)

    def rays(self, feature_size: Sequence[int], cameras: CameraInputs) -> CameraRays:
        """float32 rays through the centres of the ``(fH, fW)`` feature pixels of every view;
        the stride is ``feature_stride``, else ``image_size``, else the cameras' input size
        over the feature size. The matrices are combined in float64
        (:func:`..geometry.camera_rays`), whatever their dtype."""
        image_size = self.image_size if self.image_size is not None or \
            self.feature_stride is not None else cameras.image_size
        stride = resolve_feature_stride(feature_size, image_size, self.feature_stride)
        return camera_rays(feature_size, stride, cameras.lidar2img, cameras.img_aug,
                           cameras.lidar_aug, dtype=torch.float32)
