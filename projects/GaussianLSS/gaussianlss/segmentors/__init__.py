"""BEV segmentors (registered in mmdet3d's ``MODELS``)."""
from .bev_segmentor import GaussianLSSSegmentor, stack_camera_matrices

__all__ = ['GaussianLSSSegmentor', 'stack_camera_matrices']
