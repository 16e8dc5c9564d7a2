"""Evaluation (registered in mmdet3d's ``METRICS``): BEV segmentation IoU and the nuScenes
detection metric that reports an empty submission instead of crashing."""
from .bev_iou_metric import BEVIoUMetric, bev_confusion_counts
from .nuscenes_metric import GaussianLSSNuScenesMetric

__all__ = ['BEVIoUMetric', 'bev_confusion_counts', 'GaussianLSSNuScenesMetric']
