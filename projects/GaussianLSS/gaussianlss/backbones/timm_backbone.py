"""Image backbone from timm (EfficientNet-B4 in GaussianLSS), returning multi-scale features.

``timm.create_model(name, features_only=True, out_indices=...)`` builds the network without its
classifier. Weights are loaded by ``init_weights`` (which mmengine's runner calls before
training; building a model from a config never reads or downloads anything):

* ``checkpoint=PATH`` (or ``init_cfg=dict(type='Pretrained', checkpoint=PATH)``): a local file,
  a plain timm state dict (keys as in ``timm.create_model(name).state_dict()``) or an mmengine
  checkpoint holding one under ``state_dict``/``model``, with or without a ``model.`` or
  ``backbone.model.`` prefix;
* otherwise ``pretrained=True``: timm's own pretrained weights of ``model_name`` (its Hugging
  Face cache, downloading when online; ``pretrained_cfg_overlay=dict(file=PATH)`` points timm at
  a local copy). When they cannot be had, ``init_weights`` raises an error that says how to get
  them, or how to train from random weights on purpose (``pretrained=False``).

``model_name`` may carry a timm pretrained tag, ``'arch.tag'``: timm then uses that tag's
weights. Without a tag timm picks the architecture's default tag, which for
``tf_efficientnet_b4`` (timm 1.0) is the Noisy-Student ``ns_jft_in1k`` checkpoint, not the
authors' weights: the configs therefore name ``'tf_efficientnet_b4.aa_in1k'``.
``pretrained_tag`` is the tag timm resolved (read from the model's ``pretrained_cfg``; building
never downloads).

The authors' backbone is ``efficientnet_pytorch``'s ``EfficientNet.from_pretrained
('efficientnet-b4')`` cut after block 21. timm's ``tf_efficientnet_b4`` is the same network
(block for block, tensor for tensor; ``tools/model_converters/convert_official_checkpoint.py``
maps one onto the other) and ``tf_efficientnet_b4.aa_in1k`` is a port of the same TensorFlow
checkpoint (the AutoAugment-trained EfficientNet-B4, which efficientnet_pytorch ships since its
July 2019 release). Their layer settings are arguments here: BN eps 1e-3 (timm's ``tf_``
default) and momentum 0.01 (``bn_momentum=0.01``), drop-connect 0.2 x idx / 22 over the 22 kept
blocks (``drop_path_rate=0.2 * 32 / 22``: timm spreads the rate over all 32 blocks of B4), and
TensorFlow "same" padding fixed for a 380 x 380 input (``same_padding_input_size=380``, see
:func:`_freeze_same_padding`).

Feature levels of ``(tf_)efficientnet_b4``: index 2 = stride 8, 56 channels; index 3 =
stride 16, 160 channels (``efficientnet_b0``: 40 and 112).
"""
from __future__ import annotations

from typing import Sequence

import logging
import math

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.logging import MMLogger
from mmengine.model import BaseModule
from torch import Tensor

__all__ = ['GaussianLSSTimmBackbone', 'StaticSamePadConv2d']

_WEIGHTS_HINT = (
    "get them once on a machine with internet access (python -c \"import timm; "
    "timm.create_model('{name}', pretrained=True)\" fills the Hugging Face cache, "
    "~/.cache/huggingface; copy it over or set HF_HOME), or download the weights file and pass "
    "model.img_backbone.checkpoint=PATH; to train from random weights on purpose set "
    "model.img_backbone.pretrained=False")


class StaticSamePadConv2d(torch.nn.Conv2d):
    """A convolution with a fixed zero padding ``(left, right, top, bottom)`` before it.

    The padding TensorFlow's "same" convolution uses for one input size, kept for every input:
    what ``efficientnet_pytorch`` models built for their ImageNet resolution do.
    """

    def __init__(self, conv: torch.nn.Conv2d, padding: tuple[int, int, int, int]) -> None:
        super().__init__(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                         0, conv.dilation, conv.groups, conv.bias is not None)
        self.weight = conv.weight
        self.bias = conv.bias
        self.static_padding = tuple(int(p) for p in padding)

    def forward(self, x: Tensor) -> Tensor:
        return super().forward(F.pad(x, self.static_padding))

    def extra_repr(self) -> str:
        return super().extra_repr() + f', static_padding={self.static_padding}'


def _tf_same_padding(size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
    total = max((math.ceil(size / stride) - 1) * stride + (kernel - 1) * dilation + 1 - size, 0)
    return total // 2, total - total // 2


def _freeze_same_padding(model: torch.nn.Module, input_size: int) -> int:
    """Replace timm's dynamic "same" convolutions by ones padded as for an ``input_size``² input.

    timm's ``Conv2dSame`` computes TensorFlow's padding from each input; efficientnet_pytorch
    computes it once, for the ImageNet resolution of the model (380 for B4), and keeps it. The
    two differ where a stride-2 convolution meets an odd size at 380 but an even one at the
    real input: for B4 at 224 x 480 the first 5x5 depthwise convolution of stage 2 pads (2, 2)
    (its input is 95² at 380²) where the dynamic rule pads (1, 2) (56 x 120), a half-pixel shift
    of everything after it. Returns the number of replaced convolutions.
    """
    from timm.layers import Conv2dSame

    targets = {name: m for name, m in model.named_modules() if isinstance(m, Conv2dSame)}
    if not targets:
        return 0
    sizes: dict[str, tuple[int, int]] = {}
    hooks = [m.register_forward_pre_hook(
        lambda mod, args, name=name: sizes.__setitem__(name, tuple(args[0].shape[-2:])))
        for name, m in targets.items()]
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            model(torch.zeros(1, 3, input_size, input_size))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    for name, conv in targets.items():
        (h, w), (kh, kw) = sizes[name], conv.kernel_size
        top, bottom = _tf_same_padding(h, kh, conv.stride[0], conv.dilation[0])
        left, right = _tf_same_padding(w, kw, conv.stride[1], conv.dilation[1])
        parent = model.get_submodule(name.rpartition('.')[0]) if '.' in name else model
        setattr(parent, name.rpartition('.')[2],
                StaticSamePadConv2d(conv, (left, right, top, bottom)))
    return len(targets)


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
        model_name: timm model name, e.g. ``'tf_efficientnet_b4'`` (the authors' network),
            ``'efficientnet_b4'``, ``'regnetx_002'``, ``'resnet18'``, optionally with a timm
            pretrained tag: ``'tf_efficientnet_b4.aa_in1k'`` (the authors' weights).
        out_indices: timm feature levels to return (e.g. ``(2, 3)``: strides 8 and 16).
        pretrained: load timm's pretrained weights of ``model_name`` in ``init_weights`` when
            no ``checkpoint`` is given (see the module docstring); False: random weights.
        checkpoint: path of local weights to load (see the module docstring), or None.
        frozen_stages: freeze the stem and the first ``frozen_stages`` timm blocks/stages
            (``-1``: nothing frozen).
        norm_eval: keep BatchNorm layers in eval mode during training.
        drop_path_rate: stochastic depth of timm models that support it, spread by timm over
            all blocks of the full network (also the ones cut off here).
        same_padding_input_size: for ``tf_`` models ("same" padding): None keeps timm's
            padding computed from each input; an int ``S`` fixes it as TensorFlow computes it
            for an ``S x S`` input (efficientnet_pytorch's behaviour, ``S = 380`` for B4).
        init_cfg: mmengine init config; ``dict(type='Pretrained', checkpoint=PATH)`` loads
            ``PATH`` like ``checkpoint``.
        **timm_kwargs: other ``timm.create_model`` arguments (e.g. ``bn_momentum``,
            ``pretrained_cfg_overlay``).
    """

    def __init__(self, model_name: str = 'efficientnet_b4', out_indices: Sequence[int] = (2, 3),
                 pretrained: bool = False, checkpoint: str | None = None,
                 frozen_stages: int = -1, norm_eval: bool = False, drop_path_rate: float = 0.0,
                 same_padding_input_size: int | None = None,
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
        self.pretrained = bool(pretrained)
        arch, _, tag = model_name.partition('.')
        if arch not in timm.list_models():
            raise ValueError(f'GaussianLSSTimmBackbone: unknown timm model {arch!r}')
        if tag and model_name not in timm.list_pretrained(model_name):
            raise ValueError(
                f'GaussianLSSTimmBackbone: timm has no pretrained tag {tag!r} for {arch!r} '
                f'(its tags: {[n.partition(".")[2] for n in timm.list_pretrained(arch + ".*")]})')
        kwargs = dict(timm_kwargs)
        if drop_path_rate:
            kwargs['drop_path_rate'] = drop_path_rate
        self._timm_kwargs = kwargs
        self.model = self._create(model_name, tuple(out_indices), pretrained=False)
        self.num_truncated_blocks = _truncate_after_last_output(self.model)
        self.same_padding_input_size = same_padding_input_size
        if same_padding_input_size is not None:
            if int(same_padding_input_size) <= 0:
                raise ValueError(f'GaussianLSSTimmBackbone: same_padding_input_size must be a '
                                 f'positive int, got {same_padding_input_size!r}')
            if not _freeze_same_padding(self.model, int(same_padding_input_size)):
                raise ValueError(f'GaussianLSSTimmBackbone: same_padding_input_size is for '
                                 f'models with "same" padding (timm tf_*), {model_name!r} has '
                                 f'none')
        self.model_name = model_name
        # the tag of the weights pretrained=True loads (timm's default for the architecture when
        # model_name has none); resolved by timm without downloading anything
        self.pretrained_tag = (getattr(self.model, 'pretrained_cfg', None) or {}).get('tag')
        self.out_indices = tuple(out_indices)
        self.out_channels = tuple(self.model.feature_info.channels())
        self.strides = tuple(self.model.feature_info.reduction())
        self.frozen_stages = int(frozen_stages)
        self.norm_eval = bool(norm_eval)
        self._freeze()

    def _create(self, model_name: str, out_indices: tuple[int, ...], pretrained: bool):
        import timm
        return timm.create_model(model_name, pretrained=pretrained, features_only=True,
                                 out_indices=out_indices, **self._timm_kwargs)

    def init_weights(self) -> None:
        super().init_weights()
        if self.checkpoint is not None:
            self._load_checkpoint()
        elif self.pretrained:
            self._load_timm_pretrained()
        else:
            MMLogger.get_current_instance().info(
                f'GaussianLSSTimmBackbone: {self.model_name} starts from random weights '
                f'(pretrained=False, no checkpoint)')

    def _load_timm_pretrained(self) -> None:
        try:
            source = self._create(self.model_name, self.out_indices, pretrained=True)
        except Exception as exc:  # hub, network and file errors all end here
            raise RuntimeError(
                f'GaussianLSSTimmBackbone: the pretrained weights of timm {self.model_name!r} '
                f'could not be loaded ({type(exc).__name__}: {exc}); '
                + _WEIGHTS_HINT.format(name=self._tagged_name())) from exc
        _truncate_after_last_output(source)
        # same parameter names as self.model: the static-padding convs keep weight and bias
        self.model.load_state_dict(source.state_dict(), strict=True)
        MMLogger.get_current_instance().info(
            f'GaussianLSSTimmBackbone: loaded timm\'s pretrained {self.model_name} '
            f'({source.pretrained_cfg.get("tag") or source.pretrained_cfg.get("architecture")})')

    def _tagged_name(self) -> str:
        """``model_name`` with the pretrained tag timm resolved, for the download hint."""
        arch = self.model_name.partition('.')[0]
        return f'{arch}.{self.pretrained_tag}' if self.pretrained_tag else self.model_name

    def _load_checkpoint(self) -> None:
        import os.path as osp
        if not osp.isfile(self.checkpoint):
            raise FileNotFoundError(
                f'GaussianLSSTimmBackbone: checkpoint {self.checkpoint} not found; '
                + _WEIGHTS_HINT.format(name=self._tagged_name()))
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
        MMLogger.get_current_instance().log(
            logging.WARNING if missing else logging.INFO,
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
