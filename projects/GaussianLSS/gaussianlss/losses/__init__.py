"""Losses of the BEV heads and of depth supervision (registered in mmdet3d's ``MODELS``)."""
from .bev_losses import (GaussianLSSCenternessLoss, GaussianLSSFocalLoss, GaussianLSSOffsetLoss,
                         masked_mean, visibility_valid_mask)
from .depth_loss import GaussianLSSDepthLoss

__all__ = ['GaussianLSSFocalLoss', 'GaussianLSSCenternessLoss', 'GaussianLSSOffsetLoss',
           'GaussianLSSDepthLoss', 'masked_mean', 'visibility_valid_mask']
