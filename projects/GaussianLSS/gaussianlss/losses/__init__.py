"""Losses of the BEV heads and of depth supervision (registered in mmdet3d's ``MODELS``)."""
from .bev_losses import (GaussianLSSCenternessLoss, GaussianLSSFocalLoss, GaussianLSSOffsetLoss,
                         check_min_visibility, masked_mean, min_visibility_for,
                         visibility_valid_mask)
from .depth_loss import GaussianLSSDepthLoss

__all__ = ['GaussianLSSFocalLoss', 'GaussianLSSCenternessLoss', 'GaussianLSSOffsetLoss',
           'GaussianLSSDepthLoss', 'masked_mean', 'visibility_valid_mask',
           'check_min_visibility', 'min_visibility_for']
