"""LiDAR depth targets per image-feature pixel, for depth supervision (BEVDepth's target).

Run after the image and BEV augmentations (it reads the final camera chain), with the points
loaded by mmdet3d's ``LoadPointsFromFile`` (``coord_type='LIDAR'``), which the BEV
augmentation moves into the augmented frame::

    dict(type='LoadPointsFromFile', coord_type='LIDAR', load_dim=5, use_dim=3),
    ... GaussianLSSImageAug, GaussianLSSBEVAug ...
    dict(type='GaussianLSSLidarDepth', feature_stride=8),

The packing stage puts the map into ``data_sample.gt_depth`` and the models' ``depth_loss``
(``CameraBEVBase``) compares it with the view transformer's depth distributions.
"""
from __future__ import annotations

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import lidar_depth_map

__all__ = ['GaussianLSSLidarDepth']


@TRANSFORMS.register_module()
class GaussianLSSLidarDepth(BaseTransform):
    """Project the LiDAR points into every augmented view: the nearest depth per feature pixel.

    Reads ``points`` (mmdet3d points or an (P, 3+) array, augmented LiDAR frame),
    ``lidar2img`` and ``img_aug_matrix`` (N, 4, 4), ``lidar_aug_matrix`` (4, 4, identity if
    absent) and ``img_shape`` ``(H, W)``. Writes ``gt_depth`` (N, H / s, W / s) float32
    metres, 0 where no point falls (:func:`...geometry.lidar_depth_map`).

    Args:
        feature_stride: image pixels per feature pixel of the view transformer's input (8 for
            the configs' necks); ``H`` and ``W`` must be multiples of it.
        drop_points: remove ``points`` afterwards (a camera model does not use them).
    """

    def __init__(self, feature_stride: int = 8, drop_points: bool = True) -> None:
        if int(feature_stride) < 1:
            raise ValueError(f'feature_stride must be >= 1, got {feature_stride}')
        self.stride = int(feature_stride)
        self.drop_points = bool(drop_points)

    def transform(self, results: dict) -> dict:
        for key in ('points', 'lidar2img', 'img_aug_matrix', 'img_shape'):
            if key not in results:
                hint = (" (load them with LoadPointsFromFile(coord_type='LIDAR'))"
                        if key == 'points' else ' (run it after GaussianLSSImageAug)')
                raise KeyError(f'GaussianLSSLidarDepth needs results[{key!r}]{hint}')
        pts = results['points']
        pts = pts.tensor.numpy() if hasattr(pts, 'tensor') else np.asarray(pts)
        h, w = (int(v) for v in results['img_shape'][:2])
        if h % self.stride or w % self.stride:
            raise ValueError(f'GaussianLSSLidarDepth: img_shape {(h, w)} is not a multiple of '
                             f'feature_stride {self.stride}')
        results['gt_depth'] = lidar_depth_map(
            pts, results['lidar2img'], results['img_aug_matrix'],
            results.get('lidar_aug_matrix'), (h // self.stride, w // self.stride),
            (self.stride, self.stride))
        if self.drop_points:
            del results['points']
        return results

    def __repr__(self) -> str:
        return (f'{type(self).__name__}(feature_stride={self.stride}, '
                f'drop_points={self.drop_points})')
