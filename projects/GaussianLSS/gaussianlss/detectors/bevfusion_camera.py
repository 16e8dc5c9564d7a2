"""mmdet3d BEVFusion with an optional LiDAR branch: camera-only BEVFusion.

``GaussianLSSBEVFusionCamera`` subclasses the ``BEVFusion`` detector of mmdetection3d's
``projects/BEVFusion`` (v1.4.0). Upstream always builds and runs its LiDAR branch
(voxelization, ``pts_voxel_encoder``, ``pts_middle_encoder``), so a camera-only config cannot be
built (``MODELS.build(None)``) or run. This subclass:

* with ``pts_voxel_encoder`` and ``pts_middle_encoder`` (and ``data_preprocessor.voxelize_cfg``)
  is upstream's ``BEVFusion`` unchanged (construction and forward are upstream's);
* without them is camera-only: image backbone, neck and ``view_transform`` give the BEV, which
  goes through ``pts_backbone``/``pts_neck`` (BEVFusion's BEV encoder) into ``bbox_head``
  (e.g. ``TransFusionHead``). The points, when the pipeline loads them, still reach the view
  transformer as upstream passes them (``DepthLSSTransform`` uses them; ``GaussianLSSTransform``
  ignores them).

The view transformer is called as upstream calls it (upstream's ``extract_img_feat``:
``view_transform(img_feats, points, lidar2image, camera_intrinsics, camera2lidar,
img_aug_matrix, lidar_aug_matrix, metas)``, the BEV back). This plugin's transformers
(:class:`..view_transforms.common.ViewTransformBase`) take that call through their one
BEVFusion adapter, ``forward_bevfusion``: it builds the :class:`..structures.CameraInputs`
from the tensors and runs the same ``forward(img_feats, cameras)`` as the plugin's other
models, returning the BEV alone. Camera-only, their matrices are handed over in float64, as
the metainfo holds them; upstream's transformers get them in the image dtype, as upstream's
``extract_feat`` builds them (its ``DepthLSSTransform`` needs that).

The name: the GaussianLSS plugin's prefix + BEVFusion + Camera, the mode it adds; it is not a
GaussianLSS-specific model (any registered view transformer with BEVFusion's call works).

This module imports ``projects.BEVFusion.bevfusion`` at import time, which needs upstream's
``projects/`` on ``PYTHONPATH`` and BEVFusion's compiled ops (``bev_pool_ext``,
``voxel_layer``: upstream's package imports them unconditionally, the camera-only path never
calls them). The plugin imports this module only when that import works and otherwise
registers a builder under the same name that retries the import and raises the reason
(``detectors/__init__.py``).
"""
from __future__ import annotations

from copy import deepcopy
from typing import Any, Sequence

import numpy as np
import torch
from mmdet3d.models import Base3DDetector
from mmdet3d.registry import MODELS
from torch import Tensor

from projects.BEVFusion.bevfusion import BEVFusion
from ..view_transforms.common import ViewTransformBase
from .bev_detector import check_head_grid

__all__ = ['GaussianLSSBEVFusionCamera']

# the LiDAR-only parts of upstream's constructor; a camera-only config gives none of them
_LIDAR_KEYS = ('pts_voxel_encoder', 'pts_middle_encoder')


# force: the plugin may have registered the "upstream not importable" builder under this name
# before upstream became importable (e.g. projects/ added to sys.path later); the class wins.
@MODELS.register_module(force=True)
class GaussianLSSBEVFusionCamera(BEVFusion):
    """BEVFusion whose LiDAR branch is optional (camera-only when it is left out).

    Args:
        data_preprocessor: as upstream. Camera-only: ``voxelize_cfg`` must be absent or None
            (nothing is voxelized).
        pts_voxel_encoder, pts_middle_encoder: the LiDAR branch; both or neither. Neither:
            camera-only.
        fusion_layer: upstream's fuser of the camera and LiDAR BEVs; must be None without the
            LiDAR branch (there is one BEV).
        img_backbone, img_neck, view_transform: the camera branch, required camera-only.
        pts_backbone, pts_neck: BEVFusion's BEV encoder (``SECOND`` + ``SECONDFPN``); camera-
            only, ``pts_backbone.in_channels`` is the view transformer's ``out_channels``.
        bbox_head: e.g. ``TransFusionHead``; its ``test_cfg``/``train_cfg`` grid must be the
            BEV encoder's output grid (checked at the first forward, and the head's range
            against the view transformer's ``bev_range`` at construction when it has one).
        Other arguments: upstream's.

    Raises:
        ValueError: a partial LiDAR branch, a ``fusion_layer`` or ``voxelize_cfg`` without
            it, or a camera-only config without the camera branch or BEV encoder.
    """

    def __init__(self, data_preprocessor: dict | None = None,
                 pts_voxel_encoder: dict | None = None,
                 pts_middle_encoder: dict | None = None, fusion_layer: dict | None = None,
                 img_backbone: dict | None = None, pts_backbone: dict | None = None,
                 view_transform: dict | None = None, img_neck: dict | None = None,
                 pts_neck: dict | None = None, bbox_head: dict | None = None,
                 init_cfg: Any = None, seg_head: dict | None = None, **kwargs: Any) -> None:
        given = {k: v is not None for k, v in
                 zip(_LIDAR_KEYS, (pts_voxel_encoder, pts_middle_encoder))}
        if all(given.values()):
            self.camera_only = False
            super().__init__(data_preprocessor=data_preprocessor,
                             pts_voxel_encoder=pts_voxel_encoder,
                             pts_middle_encoder=pts_middle_encoder, fusion_layer=fusion_layer,
                             img_backbone=img_backbone, pts_backbone=pts_backbone,
                             view_transform=view_transform, img_neck=img_neck,
                             pts_neck=pts_neck, bbox_head=bbox_head, init_cfg=init_cfg,
                             seg_head=seg_head, **kwargs)
            return
        if any(given.values()):
            missing = [k for k, v in given.items() if not v]
            raise ValueError(f'GaussianLSSBEVFusionCamera: the LiDAR branch needs both '
                             f'{" and ".join(_LIDAR_KEYS)}; {missing[0]} is missing (leave '
                             f'out both for the camera-only model)')
        self._check_camera_only_cfg(data_preprocessor, fusion_layer, img_backbone,
                                    view_transform, pts_backbone, pts_neck, bbox_head)
        self.camera_only = True
        data_preprocessor = dict(data_preprocessor or dict(type='Det3DDataPreprocessor'))
        data_preprocessor.pop('voxelize_cfg', None)
        # upstream's __init__ would build the LiDAR modules from None: skip to its base, then
        # build what upstream builds for the camera and the BEV encoder
        Base3DDetector.__init__(self, data_preprocessor=data_preprocessor, init_cfg=init_cfg)
        self.pts_voxel_layer = self.pts_voxel_encoder = self.pts_middle_encoder = None
        self.fusion_layer = None
        self.voxelize_reduce = False
        self.img_backbone = MODELS.build(img_backbone)
        self.img_neck = MODELS.build(img_neck) if img_neck is not None else None
        self.view_transform = MODELS.build(view_transform)
        self.pts_backbone = MODELS.build(pts_backbone)
        self.pts_neck = MODELS.build(pts_neck)
        self.bbox_head = MODELS.build(bbox_head)
        bev_range = getattr(self.view_transform, 'bev_range', None)
        if bev_range is not None:  # this plugin's transformers; upstream's have no bev_range
            check_head_grid(self.bbox_head, bev_range)
        self._grid_checked = False
        # as upstream: the image backbone's pretrained weights are loaded at construction
        self.init_weights()

    @staticmethod
    def _check_camera_only_cfg(data_preprocessor: dict | None, fusion_layer: dict | None,
                               img_backbone: dict | None, view_transform: dict | None,
                               pts_backbone: dict | None, pts_neck: dict | None,
                               bbox_head: dict | None) -> None:
        if fusion_layer is not None:
            raise ValueError('GaussianLSSBEVFusionCamera without pts_voxel_encoder/'
                             'pts_middle_encoder is camera-only: there is one BEV and nothing '
                             'to fuse, set fusion_layer=None')
        if (data_preprocessor or {}).get('voxelize_cfg') is not None:
            raise ValueError('GaussianLSSBEVFusionCamera camera-only (no pts_voxel_encoder/'
                             'pts_middle_encoder) voxelizes nothing: set '
                             'data_preprocessor.voxelize_cfg=None')
        absent = [name for name, cfg in (('img_backbone', img_backbone),
                                         ('view_transform', view_transform),
                                         ('pts_backbone', pts_backbone), ('pts_neck', pts_neck),
                                         ('bbox_head', bbox_head)) if cfg is None]
        if absent:
            raise ValueError(f'GaussianLSSBEVFusionCamera camera-only needs {", ".join(absent)} '
                             f'(camera branch, BEVFusion BEV encoder and head)')

    def extract_feat(self, batch_inputs_dict: dict, batch_input_metas: list[dict],
                     **kwargs: Any) -> Sequence[Tensor]:
        """Camera BEV -> ``pts_backbone`` -> ``pts_neck`` camera-only; upstream's with LiDAR."""
        if not self.camera_only:
            return super().extract_feat(batch_inputs_dict, batch_input_metas, **kwargs)
        imgs = batch_inputs_dict.get('imgs')
        if imgs is None:
            raise ValueError("GaussianLSSBEVFusionCamera camera-only needs the images "
                             "(inputs['imgs'] after the data preprocessor); the pipeline packed "
                             "none (Pack3DDetInputs keys must include 'img')")
        imgs = imgs.contiguous()
        # this plugin's transformers build their rays in float64: the matrices keep the
        # metainfo's float64 (not the image dtype); upstream's get the image dtype, as upstream
        ours = isinstance(self.view_transform, ViewTransformBase)

        def per_sample(key: str, default: np.ndarray | None = None) -> Tensor:
            if default is None:
                missing = [i for i, m in enumerate(batch_input_metas) if key not in m]
                if missing:
                    raise KeyError(f"GaussianLSSBEVFusionCamera: metainfo '{key}' is missing "
                                   f"in samples {missing}; add it to Pack3DDetInputs meta_keys")
            values = [m.get(key, default) for m in batch_input_metas]
            if ours:
                return torch.as_tensor(np.asarray(values, dtype=np.float64), device=imgs.device)
            return imgs.new_tensor(np.asarray(values))

        points = batch_inputs_dict.get('points')
        bev = self.extract_img_feat(
            imgs, deepcopy(points), per_sample('lidar2img'), per_sample('cam2img'),
            per_sample('cam2lidar'), per_sample('img_aug_matrix', np.eye(4)),
            per_sample('lidar_aug_matrix', np.eye(4)), batch_input_metas)
        feats = self.pts_neck(self.pts_backbone(bev))
        if not self._grid_checked:
            self._check_head_input(bev, feats)
            self._grid_checked = True
        return feats

    def _check_head_input(self, bev: Tensor, feats: Sequence[Tensor]) -> None:
        """The head's grid (``grid_size[:2] // out_size_factor``, BEVFusion's ``[x, y]``
        order) must be the BEV encoder's output; upstream's head fails later with a bare
        shape error (e.g. 16384 vs 32400 for a 128x128 BEV under the 180x180 head)."""
        got = tuple(feats[0].shape[-2:])
        for name in ('test_cfg', 'train_cfg'):
            cfg = getattr(self.bbox_head, name, None)
            if not cfg or 'grid_size' not in cfg or 'out_size_factor' not in cfg:
                continue
            factor = int(cfg['out_size_factor'])
            want = tuple(int(g) // factor for g in cfg['grid_size'][:2])
            if got != want:
                raise ValueError(
                    f'GaussianLSSBEVFusionCamera: the BEV encoder gives a {got} map (from a '
                    f'{tuple(bev.shape[-2:])} view-transformer BEV), bbox_head {name} '
                    f'grid_size {list(cfg["grid_size"][:2])} // out_size_factor {factor} '
                    f'expects {want}; make the view transformer grid (bev_range, bev_scales) '
                    f'and the head agree (BEVFusion: +-54 m, 180 x 180)')
