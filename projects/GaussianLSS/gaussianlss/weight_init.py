"""The ``conv_init`` option: how the convolutions of a module start.

mmcv's ``ConvModule`` initialises its convolution with Kaiming's normal initialisation (fan-out,
gain for ReLU, bias 0) when it is built and again in ``init_weights``; the authors' code builds
the same layers from plain ``torch.nn`` modules (``nn.Conv2d``, torchvision's ``Bottleneck``)
and keeps PyTorch's default initialisation (``kaiming_uniform_`` with ``a = sqrt(5)``, i.e.
weights uniform in ``+-1 / sqrt(fan_in)``, and biases uniform in the same bound). For a 3x3
convolution ``C_in -> C_out`` the Kaiming fan-out std is ``sqrt(2 / (9 C_out))`` and the default
one ``1 / sqrt(27 C_in)``: 2.45x for ``C_in = C_out``, 2.25x for the 216 -> 256 branch
convolutions. BatchNorm layers start at weight 1, bias 0 either way.

``conv_init='mmcv'`` (the modules' default) keeps mmcv's initialisation; ``'pytorch'`` resets
every convolution of the module to PyTorch's default in ``init_weights``, after the
sub-modules' own initialisation and before any prior the module sets on its output biases.
"""
from __future__ import annotations

from torch import nn

__all__ = ['CONV_INITS', 'check_conv_init', 'reset_convs_to_pytorch_default']

CONV_INITS = ('mmcv', 'pytorch')


def check_conv_init(conv_init: str, init_cfg, owner: str) -> str:
    """Validate a ``conv_init`` value; ``'pytorch'`` does not go with an ``init_cfg`` (it would
    reset the convolutions that ``init_cfg`` initialised)."""
    if conv_init not in CONV_INITS:
        raise ValueError(f"{owner}: conv_init must be one of {CONV_INITS} ('mmcv': mmcv "
                         f"ConvModule's Kaiming fan-out; 'pytorch': PyTorch's default, as the "
                         f"authors' plain layers), got {conv_init!r}")
    if conv_init == 'pytorch' and init_cfg:
        raise ValueError(f"{owner}: conv_init='pytorch' resets every convolution in "
                         f"init_weights and would undo init_cfg={init_cfg!r}; give one of them")
    return conv_init


def reset_convs_to_pytorch_default(module: nn.Module) -> int:
    """``reset_parameters()`` of every convolution in ``module`` (PyTorch's default
    initialisation of weights and biases). Returns the number of convolutions reset."""
    n = 0
    for m in module.modules():
        if isinstance(m, nn.modules.conv._ConvNd):
            m.reset_parameters()
            n += 1
    return n
