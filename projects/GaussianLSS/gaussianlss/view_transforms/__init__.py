"""View transformers: image features + camera geometry -> BEV features.

* :class:`GaussianLSSTransform` — GaussianLSS: per-pixel depth Gaussians splatted with
  ``gaussianlss_ops.rasterize_bev_gaussians`` at several BEV scales, fused.
* :class:`LSSBaselineTransform` — Lift-Splat-Shoot (depth x context, sum pooling) on the same
  geometry and grid.

Both share :class:`.common.ViewTransformBase`'s call, ``bev, aux = transform(img_feats,
cameras)`` (a :class:`..structures.ViewTransformResult`: the BEV map and a
:class:`..structures.ViewTransformAux`), take mmdet3d BEVFusion's ``view_transform`` call
through ``forward_bevfusion`` and are registered in mmdet3d's ``MODELS``. The geometry they
share (the pixel grid, the rays, the exact inverse of the camera model with the image and BEV
augmentations, the depth moments) is :mod:`..geometry`.
"""
from .gaussian_lss import GaussianLSSTransform
from .lss_baseline import LSSBaselineTransform

__all__ = ['GaussianLSSTransform', 'LSSBaselineTransform']
