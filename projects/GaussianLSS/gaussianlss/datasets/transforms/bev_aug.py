"""BEV augmentation stage: rotation, scale, translation and flips of the LiDAR/BEV frame.

The augmentation is one 4x4 similarity ``M`` (:func:`...geometry.bev_aug_matrix`), applied to
the gt boxes (and points, if loaded) and composed onto ``results['lidar_aug_matrix']``
(``X_aug = lidar_aug_matrix @ X_orig``). The images are not touched: the view transformer
un-does ``M`` when lifting pixels (``inv(lidar_aug_matrix)``), so the BEV features come out in
the augmented frame. BEV targets and map layers are computed after this stage from the
augmented boxes / through ``lidar_aug_matrix``, so all of them move together.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import bev_aug_matrix, check_bev_similarity, transform_boxes_bev

__all__ = ['GaussianLSSBEVAug', 'apply_bev_matrix']


def apply_bev_matrix(results: dict, m: np.ndarray) -> dict:
    """Apply the BEV similarity ``m`` (4x4) to boxes/points in ``results`` and compose it.

    ``gt_bboxes_3d`` (mmdet3d ``LiDARInstance3DBoxes``, bottom-centre origin, optional
    velocity) is replaced by a new box object of the same type; ``points`` (mmdet3d
    ``BasePoints``) has its xyz transformed in place.
    """
    check_bev_similarity(m)
    if 'gt_bboxes_3d' in results:
        boxes = results['gt_bboxes_3d']
        tensor = boxes.tensor.detach().cpu().numpy().astype(np.float64)
        new = transform_boxes_bev(tensor, m) if len(tensor) else tensor
        results['gt_bboxes_3d'] = boxes.new_box(
            torch.as_tensor(new, dtype=boxes.tensor.dtype))
    if 'points' in results:
        pts = results['points']
        xyz = pts.tensor[:, :3].double().numpy()
        pts.tensor[:, :3] = torch.as_tensor(xyz @ m[:3, :3].T + m[:3, 3],
                                            dtype=pts.tensor.dtype)
    old = np.asarray(results.get('lidar_aug_matrix', np.eye(4)), dtype=np.float64)
    results['lidar_aug_matrix'] = m @ old
    return results


@TRANSFORMS.register_module()
class GaussianLSSBEVAug(BaseTransform):
    """Random rotation/scale/translation/flip of the BEV frame.

    ``M = F @ [s R_z(theta) | t]`` with ``theta ~ U(rot_range)`` (radians),
    ``s ~ U(scale_ratio_range)``, ``F`` negating x with probability ``flip_x_prob`` and y with
    ``flip_y_prob``, and the translation either

    * normal, added after the rotation: ``t ~ N(0, translation_std)`` (metres), or
    * uniform, applied before the rotation: the augmented frame's origin is put at
      ``c ~ U(-translation_range, translation_range)`` (independently per axis, metres, along
      the original axes), ``X_aug = F s R_z(theta) (X - c)``, i.e. ``t = -s R_z(theta) c``
      (and ``c = inv(M) @ 0``).

    In test mode ``M`` is the identity.

    The uniform form is the BEV augmentation of the GaussianLSS authors' segmentation code
    (``bev_aug_conf [30, 20, 0, 20, 0, 0]``). What was checked in their code: their 4x4 ``B``
    (a yaw ``R`` ~ U(-20, 20) degrees, a translation ``t`` uniform in +-30 m along x, +-20 m
    along y, 0 along z, in their ego frame: x forward, y left) maps augmented coordinates to
    original ones: the cameras become ``extrinsics @ B`` and the box corners
    ``B^-1 X = R^T (X - t)`` (the map patch is read at ``pose @ B``). So the ego (and the
    grid) moves to ``t`` and turns by ``R``: translation before rotation, as the uniform form
    above with ``theta = -yaw`` (the same distribution: the range is symmetric) and ``c = t``
    written in our axes. Our frame is mmdet3d's nuScenes LiDAR frame (x right, y forward; a
    yaw of -90 degrees from the ego axes, which commutes with the augmentation's yaw), so
    their +-30 m forward / +-20 m left is ``translation_range=(20, 30, 0)`` here, with
    ``rot_range=(-0.349, 0.349)``. Their rotation centre is the ego origin, ours the LiDAR
    (~1 m ahead of it): at 20 degrees that is at most ~0.35 m of extra translation.

    Writes ``lidar_aug_matrix`` (4, 4) (composed: ``M @ old``), the transformed
    ``gt_bboxes_3d``/``points``, and mmdet3d's bookkeeping keys ``pcd_rotation_angle``,
    ``pcd_scale_factor``, ``pcd_trans`` (``t``), ``pcd_horizontal_flip`` (y negated),
    ``pcd_vertical_flip`` (x negated).

    Args:
        rot_range: ``(low, high)`` yaw range in radians.
        scale_ratio_range: ``(low, high)`` uniform scale range.
        translation_std: (3,) standard deviations in metres (normal translation).
        flip_x_prob: probability of negating x (mmdet3d's 'vertical' BEV flip).
        flip_y_prob: probability of negating y (mmdet3d's 'horizontal' BEV flip).
        test_mode: no augmentation.
        translation_range: (3,) half-widths in metres of the uniform origin shift ``c``.
            At most one of ``translation_std`` and ``translation_range`` may be non-zero.
    """

    def __init__(self, rot_range: Sequence[float] = (0.0, 0.0),
                 scale_ratio_range: Sequence[float] = (1.0, 1.0),
                 translation_std: Sequence[float] = (0.0, 0.0, 0.0),
                 flip_x_prob: float = 0.0, flip_y_prob: float = 0.0,
                 test_mode: bool = False,
                 translation_range: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        if len(rot_range) != 2 or rot_range[1] < rot_range[0]:
            raise ValueError(f'rot_range must be (low, high) radians, got {rot_range!r}')
        if (len(scale_ratio_range) != 2 or scale_ratio_range[0] <= 0
                or scale_ratio_range[1] < scale_ratio_range[0]):
            raise ValueError(f'scale_ratio_range must be (low, high) > 0, '
                             f'got {scale_ratio_range!r}')
        if len(translation_std) != 3 or min(translation_std) < 0:
            raise ValueError(f'translation_std must be 3 values >= 0, got {translation_std!r}')
        if len(translation_range) != 3 or min(translation_range) < 0:
            raise ValueError(f'translation_range must be 3 values >= 0 (metres), '
                             f'got {translation_range!r}')
        if max(translation_std) > 0 and max(translation_range) > 0:
            raise ValueError('give translation_std (normal) or translation_range (uniform), not '
                             f'both: translation_std={translation_std!r}, '
                             f'translation_range={translation_range!r}')
        for name, p in (('flip_x_prob', flip_x_prob), ('flip_y_prob', flip_y_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {p}')
        self.rot_range = tuple(float(v) for v in rot_range)
        self.scale_ratio_range = tuple(float(v) for v in scale_ratio_range)
        self.translation_std = tuple(float(v) for v in translation_std)
        self.translation_range = tuple(float(v) for v in translation_range)
        self.flip_x_prob = float(flip_x_prob)
        self.flip_y_prob = float(flip_y_prob)
        self.test_mode = bool(test_mode)

    def sample_params(self) -> dict:
        """Draw one augmentation (identity in test mode)."""
        if self.test_mode:
            return dict(rotation=0.0, scale=1.0, translation=(0.0, 0.0, 0.0),
                        flip_x=False, flip_y=False)
        rotation = float(np.random.uniform(*self.rot_range))
        scale = float(np.random.uniform(*self.scale_ratio_range))
        if max(self.translation_range) > 0:
            centre = np.random.uniform(-1.0, 1.0, 3) * np.asarray(self.translation_range)
            translation = -bev_aug_matrix(rotation=rotation, scale=scale)[:3, :3] @ centre
        else:
            translation = np.random.normal(0.0, 1.0, 3) * np.asarray(self.translation_std)
        return dict(rotation=rotation, scale=scale,
                    translation=tuple(float(v) for v in translation),
                    flip_x=bool(np.random.rand() < self.flip_x_prob),
                    flip_y=bool(np.random.rand() < self.flip_y_prob))

    def transform(self, results: dict) -> dict:
        p = self.sample_params()
        m = bev_aug_matrix(**p)
        apply_bev_matrix(results, m)
        results['pcd_rotation_angle'] = p['rotation']
        results['pcd_scale_factor'] = p['scale']
        results['pcd_trans'] = np.asarray(p['translation'])
        results['pcd_horizontal_flip'] = p['flip_y']
        results['pcd_vertical_flip'] = p['flip_x']
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(rot_range={self.rot_range}, '
                f'scale_ratio_range={self.scale_ratio_range}, '
                f'translation_std={self.translation_std}, '
                f'translation_range={self.translation_range}, flip_x_prob={self.flip_x_prob}, '
                f'flip_y_prob={self.flip_y_prob}, test_mode={self.test_mode})')
