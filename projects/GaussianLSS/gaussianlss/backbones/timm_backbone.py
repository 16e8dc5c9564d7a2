"""Image backbone from timm (EfficientNet-B4 in GaussianLSS), returning multi-scale features.

``timm.create_model(name, features_only=True, out_indices=...)`` builds the network without its
classifier; it never downloads weights here (``pretrained=False``): ImageNet weights come from a
local file, through ``checkpoint=PATH`` or mmengine's
``init_cfg=dict(type='Pretrained', checkpoint=PATH)``. Both accept a plain timm state dict
(keys as in ``timm.create_model(name).state_dict()``) or an mmengine checkpoint holding one
under ``state_dict``/``model``, with or without a ``model.`` or ``backbone.model.`` prefix.

Feature levels of ``efficientnet_b4``: index 2 = stride 8, 56 channels; index 3 = stride 16,
160 channels (``efficientnet_b0``: 40 and 112).
"""
from __future__ import annotations

from typing import Sequence

import torch
from mmdet3d.registry import MODELS
from mmengine.logging import MMLogger
from mmengine.model import BaseModule
from torch import Tensor

__all__ = ['GaussianLSSTimmBackbone']


def _extract_state_dict(ckpt: dict, path: str) -> dict:
    state = ckpt
    for key in ('state_dict', 'model', 'module'):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in state.values()):
        raise ValueError(f'GaussianLSSTimmBackbone: {path} holds no state dict of tensors')
    for prefix in ('backbone.model.', 'img_backbone.model.', 'model.', 'backbone.'):
        if any(k.startswith(prefix) for k in state):
            state = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            break
    return state


def _truncate_after_last_output(model: torch.nn.Module) -> int:
    """Drop the blocks after the deepest returned level; returns how many were dropped.

    timm's ``FeatureListNet`` (ResNet, RegNet, ...) already stops at the last returned layer,
    but ``EfficientNetFeatures`` builds and runs every block: for ``efficientnet_b4`` with
    ``out_indices=(2, 3)`` its stride-32 stages 5-6 (13.1 M of 16.7 M parameters) would be
    computed and never used, and DDP with ``find_unused_parameters=False`` stops at the second
    iteration on parameters that got no gradient. Cutting them gives the authors' network
    (blocks 0-21 of EfficientNet-B4).
    """
    stage_out = getattr(model, '_stage_out_idx', None)
    blocks = getattr(model, 'blocks', None)
    if not stage_out or not isinstance(blocks, torch.nn.Sequential) or \
            getattr(model, 'feature_hooks', None) is not None:
        return 0
    # forward appends the output of blocks[i] when i + 1 is in _stage_out_idx (0 = the stem)
    keep = max(stage_out)
    dropped = len(blocks) - keep
    if dropped > 0:
        model.blocks = blocks[:keep]
    return max(dropped, 0)


@MODELS.register_module()
class GaussianLSSTimmBackbone(BaseModule):
    """A timm model with ``features_only=True``: forward returns a tuple of feature maps.

    Args:
        model_name: timm model name, e.g. ``'efficientnet_b4'``, ``'efficientnet_b0'``,
            ``'resnet18'``.
        out_indices: timm feature levels to return (e.g. ``(2, 3)``: strides 8 and 16).
        checkpoint: path of local weights to load (see the module docstring), or None for
            random initialisation.
        frozen_stages: freeze the stem and the first ``frozen_stages`` timm blocks/stages
            (``-1``: nothing frozen).
        norm_eval: keep BatchNorm layers in eval mode during training.
        drop_path_rate: stochastic depth of timm models that support it.
        init_cfg: mmengine init config; ``dict(type='Pretrained', checkpoint=PATH)`` loads
            ``PATH`` like ``checkpoint``.
        **timm_kwargs: other ``timm.create_model`` arguments.
    """

    def __init__(self, model_name: str = 'efficientnet_b4', out_indices: Sequence[int] = (2, 3),
                 checkpoint: str | None = None, frozen_stages: int = -1,
                 norm_eval: bool = False, drop_path_rate: float = 0.0,
                 init_cfg: dict | None = None, **timm_kwargs) -> None:
        import timm

        pretrained_path = None
        if isinstance(init_cfg, dict) and init_cfg.get('type') == 'Pretrained':
            pretrained_path = init_cfg.get('checkpoint')
            init_cfg = None  # loaded by init_weights below, into the timm module
        super().__init__(init_cfg=init_cfg)
        if checkpoint is not None and pretrained_path is not None and \
                checkpoint != pretrained_path:
            raise ValueError('GaussianLSSTimmBackbone: give the weights either as checkpoint '
                             'or as init_cfg Pretrained, not two different files')
        self.checkpoint = checkpoint or pretrained_path
        if model_name not in timm.list_models():
            raise ValueError(f'GaussianLSSTimmBackbone: unknown timm model {model_name!r}')
        kwargs = dict(timm_kwargs)
        if drop_path_rate:
            kwargs['drop_path_rate'] = drop_path_rate
        self.model = timm.create_model(model_name, pretrained=False, features_only=True,
                                       out_indices=tuple(out_indices), **kwargs)
        self.num_truncated_blocks = _truncate_after_last_output(self.model)
        self.model_name = model_name
        self.out_indices = tuple(out_indices)
        self.out_channels = tuple(self.model.feature_info.channels())
        self.strides = tuple(self.model.feature_info.reduction())
        self.frozen_stages = int(frozen_stages)
        self.norm_eval = bool(norm_eval)
        self._freeze()

    def init_weights(self) -> None:
        super().init_weights()
        if self.checkpoint is None:
            return
        ckpt = torch.load(self.checkpoint, map_location='cpu')
        state = _extract_state_dict(ckpt, self.checkpoint)
        own = self.model.state_dict()
        # features_only models drop the head (conv_head, classifier / fc) and the blocks after
        # the deepest returned level: those keys of a full-model checkpoint are not used.
        usable = {k: v for k, v in state.items() if k in own}
        unused = len(state) - len(usable)
        if not usable:
            raise ValueError(f'GaussianLSSTimmBackbone: no key of {self.checkpoint} matches '
                             f'timm {self.model_name!r} (first keys: {list(state)[:3]})')
        shapes = [k for k, v in usable.items() if v.shape != own[k].shape]
        if shapes:
            raise ValueError(f'GaussianLSSTimmBackbone: {self.checkpoint} has wrong shapes for '
                             f'{shapes[:5]}; is it a {self.model_name!r} checkpoint?')
        missing = sorted(set(own) - set(usable))
        self.model.load_state_dict(usable, strict=False)
        MMLogger.get_current_instance().info(
            f'GaussianLSSTimmBackbone: loaded {len(usable)} tensors from {self.checkpoint}'
            + (f'; missing {len(missing)} (e.g. {missing[:3]})' if missing else '')
            + (f'; {unused} tensors of layers this feature extractor does not have (head, '
               f'blocks after the last returned level) not used' if unused else ''))

    def _freeze(self) -> None:
        if self.frozen_stages < 0:
            return
        children = list(self.model.named_children())
        # timm feature models list the stem modules first, then blocks/stages (a ModuleList or
        # Sequential); freeze everything up to the requested block.
        frozen_blocks = 0
        for name, module in children:
            if name in ('blocks', 'stages', 'layers'):
                for block in list(module.children())[:self.frozen_stages]:
                    block.eval()
                    for p in block.parameters():
                        p.requires_grad = False
                frozen_blocks = self.frozen_stages
                break
            if name.startswith('layer') and frozen_blocks >= self.frozen_stages:
                break
            module.eval()
            for p in module.parameters():
                p.requires_grad = False
            if name.startswith('layer'):
                frozen_blocks += 1

    def train(self, mode: bool = True) -> 'GaussianLSSTimmBackbone':
        super().train(mode)
        self._freeze()
        if mode and self.norm_eval:
            for m in self.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self

    def forward(self, x: Tensor) -> tuple[Tensor, ...]:
        """Args:
            x: (B, 3, H, W) normalised images (B may be batch x views).

        Returns:
            Tuple of (B, C_i, H / s_i, W / s_i) maps, one per ``out_indices`` entry, channels
            ``self.out_channels`` and strides ``self.strides``.
        """
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f'GaussianLSSTimmBackbone: x must be (B, 3, H, W), '
                             f'got {tuple(x.shape)}')
        return tuple(self.model(x))
