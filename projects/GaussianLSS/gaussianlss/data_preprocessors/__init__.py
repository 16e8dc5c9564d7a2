"""Batch augmentations run by the data preprocessor (``batch_augments``) in training."""
from .grid_mask import GaussianLSSGridMask

__all__ = ['GaussianLSSGridMask']
