"""A CenterHead task head with one branch for the box and one for the heatmap.

mmdet3d's ``SeparateHead`` gives every output of a CenterHead task its own branch (``reg``,
``height``, ``dim``, ``rot``, ``vel``, ``heatmap``: six hidden convolutions a task, 36 for
the six nuScenes tasks). On a CPU those hidden convolutions are most of the head's time, and
they are compute-bound. :class:`GaussianLSSBoxTaskHead` keeps the heatmap branch and computes
all box regressions from one shared branch, whose last convolution has the regressions'
channels side by side (10 for nuScenes with velocity); ``forward`` returns the same dict of
named maps, so CenterHead's losses, targets and decoding are unchanged. A drop-in for the
``separate_head`` of a ``CenterHead``::

    separate_head=dict(type='GaussianLSSBoxTaskHead', init_bias=-2.19, final_kernel=3,
                       head_conv=32)
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from mmcv.cnn import ConvModule, build_conv_layer
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn

__all__ = ['GaussianLSSBoxTaskHead']


def _branch(in_channels: int, hidden: int, out_channels: int, num_conv: int, kernel: int,
            conv_cfg: dict, norm_cfg: dict, bias) -> nn.Sequential:
    """``num_conv - 1`` conv-norm-ReLU layers of ``hidden`` channels, then a plain conv."""
    layers = []
    c_in = in_channels
    for _ in range(num_conv - 1):
        layers.append(ConvModule(c_in, hidden, kernel_size=kernel, padding=kernel // 2,
                                 bias=bias, conv_cfg=conv_cfg, norm_cfg=norm_cfg))
        c_in = hidden
    layers.append(build_conv_layer(conv_cfg, c_in, out_channels, kernel_size=kernel,
                                   padding=kernel // 2, bias=True))
    return nn.Sequential(*layers)


@MODELS.register_module()
class GaussianLSSBoxTaskHead(BaseModule):
    """One CenterHead task: a heatmap branch and one shared branch for every box output.

    Args:
        in_channels: channels of the CenterHead's shared convolution.
        heads: ``{name: (channels, num_conv)}`` as CenterHead builds it (its
            ``common_heads`` plus ``heatmap``). ``heatmap`` gets its own branch; the others
            share one of ``max(num_conv)`` layers whose output is split by channels in the
            order of ``heads``.
        head_conv: hidden channels of the heatmap branch.
        box_head_conv: hidden channels of the shared box branch (default ``head_conv``).
        final_kernel: kernel size of every convolution of both branches (as SeparateHead).
        init_bias: initial bias of the heatmap's last convolution (the focal-loss prior).
    """

    def __init__(self, in_channels: int, heads: Dict[str, Tuple[int, int]],
                 head_conv: int = 64, box_head_conv: Optional[int] = None,
                 final_kernel: int = 1, init_bias: float = -2.19,
                 conv_cfg: dict = dict(type='Conv2d'), norm_cfg: dict = dict(type='BN2d'),
                 bias='auto', init_cfg=None, **kwargs) -> None:
        if init_cfg is not None:
            raise ValueError('GaussianLSSBoxTaskHead: init_cfg is not supported (the heatmap '
                             'bias comes from init_bias, the convolutions are Kaiming-initialised '
                             f'as in SeparateHead); got init_cfg={init_cfg!r}')
        super().__init__(init_cfg=dict(type='Kaiming', layer='Conv2d'))
        if 'heatmap' not in heads:
            raise KeyError(f"GaussianLSSBoxTaskHead: heads has no 'heatmap' entry: "
                           f'{sorted(heads)}')
        box = {name: spec for name, spec in heads.items() if name != 'heatmap'}
        if not box:
            raise ValueError('GaussianLSSBoxTaskHead: heads holds only the heatmap; '
                             'use mmdet3d SeparateHead for a heatmap-only task')
        self.heads = dict(heads)
        self.init_bias = init_bias
        self.box_names = list(box)
        self.box_channels = [int(box[name][0]) for name in self.box_names]
        num_heatmap, heatmap_convs = heads['heatmap']
        self.heatmap = _branch(in_channels, head_conv, num_heatmap, heatmap_convs, final_kernel,
                               conv_cfg, norm_cfg, bias)
        box_convs = max(int(spec[1]) for spec in box.values())
        self.box = _branch(in_channels, box_head_conv or head_conv, sum(self.box_channels),
                           box_convs, final_kernel, conv_cfg, norm_cfg, bias)

    def init_weights(self) -> None:
        super().init_weights()
        self.heatmap[-1].bias.data.fill_(self.init_bias)

    def forward(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        """The CenterHead task's maps: ``{name: (B, channels, H, W)}`` for every entry of
        ``heads`` (the box outputs are channel slices of the shared branch's output)."""
        out = dict(zip(self.box_names, self.box(x).split(self.box_channels, dim=1)))
        out['heatmap'] = self.heatmap(x)
        return out
