"""Image neck of GaussianLSS: align backbone levels to one stride, concatenate, mix.

GaussianLSS (like CVT and PointBEV before it) lifts features at stride 8. The neck brings the
stride-16 level of the backbone up to stride 8, concatenates it with the stride-8 level and
mixes the result with two 3x3 conv blocks, so every feature pixel sees both the fine and the
coarse context. For EfficientNet-B4 the two levels have 56 and 160 channels.
"""
from typing import Sequence, Tuple

import torch
import torch.nn.functional as F
from mmcv.cnn import ConvModule
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import Tensor


@MODELS.register_module()
class AlignConcatNeck(BaseModule):
    """Resample the selected backbone levels to the first one's size and fuse them.

    Args:
        in_channels: channels of each selected level, in the order of ``in_indices``.
        out_channels: channels of the fused feature map.
        in_indices: which backbone outputs to use; the first one sets the output size
            (e.g. ``(0, 1)`` for the stride-8 and stride-16 levels of a two-level backbone).
        upsample_mode: interpolation used to resample the other levels
            (``torch.nn.functional.interpolate`` modes).
        norm_cfg: normalisation of the conv blocks (``dict(type='BN')``; ``SyncBN`` for
            multi-GPU training).
        act_cfg: activation of the conv blocks.
        init_cfg: mmengine initialisation config.
    """

    def __init__(self,
                 in_channels: Sequence[int],
                 out_channels: int,
                 in_indices: Sequence[int] = (0, 1),
                 upsample_mode: str = 'bilinear',
                 norm_cfg: dict = dict(type='BN'),
                 act_cfg: dict = dict(type='ReLU'),
                 init_cfg=None) -> None:
        super().__init__(init_cfg=init_cfg)
        if len(in_channels) != len(in_indices):
            raise ValueError(f'AlignConcatNeck: in_channels {list(in_channels)} must give one '
                             f'channel count per entry of in_indices {list(in_indices)}')
        self.in_channels = tuple(in_channels)
        self.in_indices = tuple(in_indices)
        self.upsample_mode = upsample_mode
        conv = dict(kernel_size=3, padding=1, norm_cfg=norm_cfg, act_cfg=act_cfg)
        self.fuse = torch.nn.Sequential(
            ConvModule(sum(in_channels), out_channels, **conv),
            ConvModule(out_channels, out_channels, **conv))

    def forward(self, feats: Sequence[Tensor]) -> Tuple[Tensor]:
        """Fuse backbone levels.

        Args:
            feats: backbone outputs, each (B, C_l, H_l, W_l); with multi-view input B is
                batch x views.

        Returns:
            A one-element tuple (mmdet's neck convention) holding the fused map
            (B, out_channels, H_0, W_0), where level ``in_indices[0]`` is (H_0, W_0).
        """
        if max(self.in_indices) >= len(feats):
            raise ValueError(f'AlignConcatNeck: in_indices {self.in_indices} asks for level '
                             f'{max(self.in_indices)} but the backbone gave {len(feats)} levels')
        levels = [feats[i] for i in self.in_indices]
        for i, (level, channels) in enumerate(zip(levels, self.in_channels)):
            if level.shape[1] != channels:
                raise ValueError(f'AlignConcatNeck: level {self.in_indices[i]} has '
                                 f'{level.shape[1]} channels, in_channels says {channels}')
        size = levels[0].shape[-2:]
        aligned = [levels[0]] + [
            F.interpolate(level, size=size, mode=self.upsample_mode,
                          align_corners=False if self.upsample_mode in ('bilinear', 'bicubic')
                          else None)
            for level in levels[1:]
        ]
        return (self.fuse(torch.cat(aligned, dim=1)), )
