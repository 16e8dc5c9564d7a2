"""View transformers: image features + camera geometry -> BEV features.

* :class:`GaussianLSSTransform` — GaussianLSS: per-pixel depth Gaussians splatted with
  ``gaussianlss_ops.rasterize_bev_gaussians`` at several BEV scales, fused.
* :class:`LSSBaselineTransform` — Lift-Splat-Shoot (depth x context, sum pooling) on the same
  geometry and grid.
* :mod:`.camera_geometry` — the pixel grid, rays and the exact inverse of the camera model
  (image and BEV augmentation included), shared by both.

Both share :class:`.common.ViewTransformBase`'s call, ``bev, aux = transform(img_feats,
cameras)`` (a :class:`..structures.ViewTransformResult`: the BEV map and a
:class:`..structures.ViewTransformAux`), take mmdet3d BEVFusion's ``view_transform`` call
through ``forward_bevfusion`` and are registered in mmdet3d's ``MODELS``.
"""
from . import camera_geometry
from .gaussian_lss import GaussianLSSTransform
from .lss_baseline import LSSBaselineTransform

__all__ = ['GaussianLSSTransform', 'LSSBaselineTransform', 'camera_geometry']
