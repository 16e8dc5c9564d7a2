"""Task modules of the query detector (registered in mmdet3d's ``TASK_UTILS``): the 3D box
code and NMS-free decoder, the 3D box L1 match cost and the Hungarian assigner."""
from .box3d_coder import GaussianLSSNMSFreeCoder, decode_box_code, encode_box_code
from .hungarian_assigner_3d import GaussianLSSBBox3DL1Cost, GaussianLSSHungarianAssigner3D

__all__ = ['GaussianLSSNMSFreeCoder', 'GaussianLSSBBox3DL1Cost', 'GaussianLSSHungarianAssigner3D',
           'encode_box_code', 'decode_box_code']
