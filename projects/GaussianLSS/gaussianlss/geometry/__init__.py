r"""The plugin's geometry: frames, the BEV grid, augmentation matrices, the camera chain and its
exact inverse, depth targets and depth moments — the one place every layer takes them from.

This package sits at the bottom of the plugin: it imports numpy and torch only, nothing of the
plugin, and the data pipeline (``datasets/``), the typed batch data (``structures.py``), the
view transformers, the detectors, the pictures, the metrics, ``gaussianlss_tools/`` and
``tools/`` all import from it. The data pipeline works on one sample in numpy (float64), the
models on batches of tensors; where both need the same quantity the two variants sit side by
side in one submodule: the torch function has the plain name, its numpy twin ends in ``_np``.

Conventions (the project's frames, used by every module):

* **BEV frame** — mmdet3d's LiDAR frame (x right, y forward, z up) *after* the BEV
  augmentation. The grid covers ``[x_min, x_max) x [y_min, y_max)`` at ``resolution`` metres
  per pixel; BEV pixel ``(row r, column c)`` has its centre at ``x = x_min + (c + 0.5) res``,
  ``y = y_min + (r + 0.5) res``. "BEV pixel units" are the continuous coordinates
  ``u = (x - x_min) / res`` (along columns) and ``v = (y - y_min) / res`` (along rows), so the
  centre of pixel ``(r, c)`` is ``(u, v) = (c + 0.5, r + 0.5)``: the convention of
  ``gaussianlss_ops.rasterize_bev_gaussians`` (x = column, y = row). :class:`BEVGrid` (numpy)
  and :func:`metric_to_bev_pixels` (torch) compute them.
* **Image coordinates** — continuous, pixel ``(row i, column j)`` covers ``[j, j+1) x [i, i+1)``
  and has its centre at ``(j + 0.5, i + 0.5)``. nuScenes intrinsics are used as they are.
  Feature pixel ``(i, j)`` of a map with stride ``(s_y, s_x)`` is the image point
  ``((j + 0.5) s_x, (i + 0.5) s_y)`` (:func:`feature_pixel_centers`).
* **Camera chain** — ``lidar2img = cam2img @ lidar2cam`` (4x4). A point ``X`` (metres) of the
  *augmented* LiDAR frame is projected as::

      P = lidar2img @ inv(lidar_aug_matrix) @ [X, 1]         # (u*d, v*d, d, 1)
      d = P[2];  (u, v) = P[:2] / d                          # perspective divide
      (u', v') = (img_aug_matrix @ [u, v, d, 1])[:2]         # augmented pixel

  ``img_aug_matrix`` has BEVFusion's layout: ``[:2, :2]`` the 2x2 linear part (scale, flip,
  rotation) and ``[:2, 3]`` the translation in pixels, acting on the divided pixel
  ``(u, v, d, 1)``; its depth row is the identity, so depth is unchanged. Use
  :func:`project_points_np` / :func:`project_points` rather than re-deriving this; the exact
  inverse (:func:`camera_rays`, :func:`unproject_pixels`) is derived in :mod:`.camera`.
* **lidar_aug_matrix** maps original LiDAR coordinates to augmented ones:
  ``X_aug = lidar_aug_matrix @ X``.

Submodules (everything is re-exported here: import from the package):

* :mod:`.bev` — the BEV frame. numpy: :class:`BEVGrid`, :func:`bev_aug_matrix`,
  :func:`check_bev_similarity`, :func:`transform_boxes_bev`, :func:`box_bev_corners`,
  :func:`fill_polygons`; torch: :func:`bev_pixels_per_metre`, :func:`metric_to_bev_pixels`,
  :func:`bev_pixel_centers`.
* :mod:`.camera` — the camera chain. numpy: :func:`image_aug_affine`, :func:`affine3_to_aug4`,
  :func:`project_points_np`; torch: :func:`project_points` (its twin), the exact inverse
  :func:`unproject_pixels` and :func:`camera_rays` (:class:`CameraRays`, :func:`ray_matrices`,
  :func:`feature_pixel_centers`, :func:`resolve_feature_stride`),
  :func:`lidar2img_from_intrinsics`, :func:`check_img_aug_matrix`,
  :func:`check_lidar_aug_matrix`.
* :mod:`.depth` — depth along the rays. numpy: :func:`lidar_depth_map` (the LiDAR depth target),
  :func:`depth_moments_np`; torch: :func:`depth_moments` (mean and variance of a depth
  distribution; its numpy twin computes the same formula).
"""
from .bev import (BEVGrid, bev_aug_matrix, bev_pixel_centers, bev_pixels_per_metre,
                  box_bev_corners, check_bev_similarity, fill_polygons, metric_to_bev_pixels,
                  transform_boxes_bev)
from .camera import (CameraRays, affine3_to_aug4, camera_rays, check_img_aug_matrix,
                     check_lidar_aug_matrix, feature_pixel_centers, image_aug_affine,
                     lidar2img_from_intrinsics, project_points, project_points_np, ray_matrices,
                     resolve_feature_stride, unproject_pixels)
from .depth import depth_moments, depth_moments_np, lidar_depth_map

__all__ = [
    # bev
    'BEVGrid', 'bev_aug_matrix', 'check_bev_similarity', 'transform_boxes_bev',
    'box_bev_corners', 'fill_polygons', 'bev_pixels_per_metre', 'metric_to_bev_pixels',
    'bev_pixel_centers',
    # camera
    'image_aug_affine', 'affine3_to_aug4', 'project_points_np', 'project_points',
    'unproject_pixels', 'camera_rays', 'CameraRays', 'ray_matrices', 'feature_pixel_centers',
    'resolve_feature_stride', 'lidar2img_from_intrinsics', 'check_img_aug_matrix',
    'check_lidar_aug_matrix',
    # depth
    'lidar_depth_map', 'depth_moments', 'depth_moments_np',
]
