"""U-Net-like BEV decoder of GaussianLSS (supplementary "Model Structure", as in LSS/CVT).

Shape flow for a (B, C_in, H, W) BEV map with ``channels = (c1, c2, c3)``::

    stem   k x k conv, stride 2          -> (B, c1, H/2, W/2)
    enc1   n residual bottlenecks         -> x1 (B, c1, H/2, W/2)
    enc2   3x3 stride 2 + n bottlenecks   -> x2 (B, c2, H/4, W/4)
    enc3   3x3 stride 2 + n bottlenecks   -> x3 (B, c3, H/8, W/8)
    up1    upsample x3 to x2, concat x2, 3x3 conv + n bottlenecks -> (B, c1, H/4, W/4)
    up2    upsample to x1, concat x1, 3x3 conv + n bottlenecks    -> (B, c1, H/2, W/2)
    up3    upsample to (H, W), 3x3 conv                           -> (B, C_out, H, W)

Upsampling is bilinear to the skip's exact size, so any H, W works (200 -> 100 -> 50 -> 25).

``flip_rows=True`` runs all of it on the map with its rows reversed and reverses the output
back. The authors' BEV map has the front at row 0, this project's the rear (its rows follow y,
see :mod:`..geometry`); their stride-2 convolutions sample the rows 0, 2, 4, ... counted
from the front, so a decoder converted from their checkpoint computes exactly what theirs
computes only in their row order.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor, nn

from ..weight_init import check_conv_init, reset_convs_to_pytorch_default

__all__ = ['GaussianLSSUNetDecoder', 'ResBottleneck']


class ResBottleneck(nn.Module):
    """Residual bottleneck at constant width: 1x1 (C/4) -> 3x3 (C/4) -> 1x1 (C), + identity."""

    def __init__(self, channels: int, norm_cfg: dict, act_cfg: dict) -> None:
        super().__init__()
        mid = max(channels // 4, 1)
        self.body = nn.Sequential(
            ConvModule(channels, mid, 1, norm_cfg=norm_cfg, act_cfg=act_cfg),
            ConvModule(mid, mid, 3, padding=1, norm_cfg=norm_cfg, act_cfg=act_cfg),
            ConvModule(mid, channels, 1, norm_cfg=norm_cfg, act_cfg=None))
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(x + self.body(x))


@MODELS.register_module()
class GaussianLSSUNetDecoder(BaseModule):
    """Three-level encoder-decoder with skip connections on the BEV map.

    Args:
        in_channels: channels of the view transformer's BEV map.
        channels: widths ``(c1, c2, c3)`` of the three encoder levels (official: 128, 128, 256).
        out_channels: channels of the output map (the heads' input).
        num_blocks: residual bottlenecks per level.
        stem_kernel: kernel size of the stride-2 stem conv (official: 7).
        flip_rows: decode the map in reversed row order (front first, as the authors' code
            lays out its BEV) and return it in this project's order (see the module docstring).
        norm_cfg: normalisation layers (``dict(type='BN')``).
        act_cfg: activation layers.
        init_cfg: mmengine init config.
        conv_init: ``'mmcv'`` (default: ConvModule's Kaiming fan-out) or ``'pytorch'``: every
            convolution reset to PyTorch's default in ``init_weights``, as the authors'
            ``BevEncode`` (plain ``nn.Conv2d`` and torchvision bottlenecks;
            :mod:`..weight_init`).
    """

    def __init__(self, in_channels: int = 128, channels: Sequence[int] = (128, 128, 256),
                 out_channels: int = 128, num_blocks: int = 2, stem_kernel: int = 7,
                 flip_rows: bool = False, norm_cfg: dict = dict(type='BN'),
                 act_cfg: dict = dict(type='ReLU'), init_cfg=None,
                 conv_init: str = 'mmcv') -> None:
        super().__init__(init_cfg=init_cfg)
        self.conv_init = check_conv_init(conv_init, init_cfg, 'GaussianLSSUNetDecoder')
        if len(channels) != 3:
            raise ValueError(f'GaussianLSSUNetDecoder: channels must be 3 widths, got {channels}')
        if stem_kernel % 2 != 1:
            raise ValueError(f'GaussianLSSUNetDecoder: stem_kernel must be odd, got {stem_kernel}')
        c1, c2, c3 = (int(c) for c in channels)
        self.in_channels = int(in_channels)
        self.out_channels = int(out_channels)
        self.flip_rows = bool(flip_rows)
        conv = dict(norm_cfg=norm_cfg, act_cfg=act_cfg)

        def blocks(c: int) -> list[nn.Module]:
            return [ResBottleneck(c, norm_cfg, act_cfg) for _ in range(num_blocks)]

        self.stem = ConvModule(in_channels, c1, stem_kernel, stride=2,
                               padding=stem_kernel // 2, **conv)
        self.enc1 = nn.Sequential(*blocks(c1))
        self.enc2 = nn.Sequential(ConvModule(c1, c2, 3, stride=2, padding=1, **conv), *blocks(c2))
        self.enc3 = nn.Sequential(ConvModule(c2, c3, 3, stride=2, padding=1, **conv), *blocks(c3))
        self.up1 = nn.Sequential(ConvModule(c3 + c2, c1, 3, padding=1, **conv), *blocks(c1))
        self.up2 = nn.Sequential(ConvModule(c1 + c1, c1, 3, padding=1, **conv), *blocks(c1))
        self.up3 = ConvModule(c1, out_channels, 3, padding=1, **conv)

    def init_weights(self) -> None:
        super().init_weights()
        if self.conv_init == 'pytorch':
            reset_convs_to_pytorch_default(self)

    @staticmethod
    def _up(x: Tensor, size) -> Tensor:
        return F.interpolate(x, size=size, mode='bilinear', align_corners=False)

    def forward(self, x: Tensor) -> Tensor:
        """Args:
            x: (B, C_in, H, W) BEV features.

        Returns:
            (B, C_out, H, W) decoded BEV features.
        """
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f'GaussianLSSUNetDecoder: x must be (B, {self.in_channels}, H, W), '
                             f'got {tuple(x.shape)}')
        if self.flip_rows:
            x = x.flip(-2)
        size = x.shape[-2:]
        x1 = self.enc1(self.stem(x))
        x2 = self.enc2(x1)
        x3 = self.enc3(x2)
        y = self.up1(torch.cat([x2, self._up(x3, x2.shape[-2:])], dim=1))
        y = self.up2(torch.cat([x1, self._up(y, x1.shape[-2:])], dim=1))
        y = self.up3(self._up(y, size))
        return y.flip(-2) if self.flip_rows else y
