"""BEV heads (registered in mmdet3d's ``MODELS``)."""
from .bev_seg_head import GaussianLSSBEVSegHead

__all__ = ['GaussianLSSBEVSegHead']
