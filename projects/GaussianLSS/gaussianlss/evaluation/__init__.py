"""Evaluation of BEV segmentation (registered in mmdet3d's ``METRICS``)."""
from .bev_iou_metric import BEVIoUMetric, bev_confusion_counts

__all__ = ['BEVIoUMetric', 'bev_confusion_counts']
