"""BEV heads (registered in mmdet3d's ``MODELS``)."""
from .bev_query_head import GaussianLSSBEVQueryHead
from .bev_seg_head import GaussianLSSBEVSegHead
from .center_task_head import GaussianLSSBoxTaskHead
from .sparse_query_head import GaussianLSSSparseQueryHead

__all__ = ['GaussianLSSSparseQueryHead', 'GaussianLSSBEVSegHead', 'GaussianLSSBEVQueryHead',
           'GaussianLSSBoxTaskHead']
