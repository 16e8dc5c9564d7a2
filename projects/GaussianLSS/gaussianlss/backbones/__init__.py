"""Image backbones (registered in mmdet3d's ``MODELS``); mmdet's ``ResNet`` is used as is."""
from .timm_backbone import GaussianLSSTimmBackbone

__all__ = ['GaussianLSSTimmBackbone']
