"""BEV heads (registered in mmdet3d's ``MODELS``)."""
from .bev_seg_head import GaussianLSSBEVSegHead
from .bev_query_head import GaussianLSSBEVQueryHead  # noqa: F401

__all__ = ['GaussianLSSBEVSegHead']
