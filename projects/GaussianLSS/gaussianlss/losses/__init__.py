"""Losses of the BEV heads (registered in mmdet3d's ``MODELS``)."""
from .bev_losses import (GaussianLSSCenternessLoss, GaussianLSSFocalLoss, GaussianLSSOffsetLoss,
                         masked_mean, visibility_valid_mask)

__all__ = ['GaussianLSSFocalLoss', 'GaussianLSSCenternessLoss', 'GaussianLSSOffsetLoss',
           'masked_mean', 'visibility_valid_mask']
