"""Packing stage: mmdet3d inputs/data samples plus the BEV targets.

Output of :class:`PackGaussianLSSInputs` (per sample)::

    inputs['img']                      (N, 3, H, W) uint8 tensor (float32 if loaded as float)
    data_samples: Det3DDataSample
      .gt_instances_3d.bboxes_3d       LiDARInstance3DBoxes (augmented LiDAR frame)
      .gt_instances_3d.labels_3d       (M,) int64 (-1 = not a detection class)
      .gt_bev: PixelData (all fields (C, H_bev, W_bev))
          .seg        (G, H, W) float32 {0, 1}        groups: metainfo['bev_target_groups']
          .center     (G, H, W) float32
          .offset     (2G, H, W) float32 pixels, channel 2g = x/column, 2g+1 = y/row of group g
          .visibility (G, H, W) int64 (0 outside objects, else nuScenes token 1-4)
          .map        (L, H, W) float32 {0, 1}        layers: metainfo['bev_map_layers']
      .gt_depth                        (N, fH, fW) float32 metres, 0 = no LiDAR point
                                       (with GaussianLSSLidarDepth)
      .metainfo: cam2img, lidar2cam, lidar2img, cam2lidar, img_aug_matrix (N, 4, 4),
                 lidar_aug_matrix (4, 4) as float64 numpy, plus the keys of ``meta_keys``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from mmdet3d.datasets.transforms import Pack3DDetInputs
from mmdet3d.registry import TRANSFORMS
from mmengine.structures import PixelData

__all__ = ['PackGaussianLSSInputs', 'GAUSSIANLSS_META_KEYS']

GAUSSIANLSS_META_KEYS = (
    'img_path', 'filename', 'cam_names', 'ori_shape', 'img_shape', 'pad_shape',
    'ori_img_shapes', 'scale_factor', 'num_views', 'num_ref_frames', 'box_mode_3d',
    'box_type_3d', 'sample_idx', 'token', 'timestamp', 'lidar_path', 'map_location',
    'cam2img', 'ori_cam2img', 'lidar2cam', 'lidar2img', 'cam2lidar', 'ego2global',
    'img_aug_matrix', 'lidar_aug_matrix', 'img_aug_params',
    'pcd_rotation_angle', 'pcd_scale_factor', 'pcd_trans', 'pcd_horizontal_flip',
    'pcd_vertical_flip', 'bev_target_groups', 'bev_map_layers', 'bev_range', 'bev_resolution',
)

# results key -> (gt_bev field, dtype)
_BEV_FIELDS = {
    'gt_bev_seg': ('seg', torch.float32),
    'gt_bev_center': ('center', torch.float32),
    'gt_bev_offset': ('offset', torch.float32),
    'gt_bev_visibility': ('visibility', torch.int64),
    'gt_bev_map': ('map', torch.float32),
}


@TRANSFORMS.register_module()
class PackGaussianLSSInputs(Pack3DDetInputs):
    """``Pack3DDetInputs`` that also packs the BEV targets into ``data_sample.gt_bev``.

    See the module docstring for the exact output. BEV target keys that are absent from
    ``results`` are simply not packed (e.g. no ``map`` without :class:`GaussianLSSMapLayers`).

    Args:
        keys: keys packed by ``Pack3DDetInputs`` (inputs and gt instances).
        meta_keys: keys copied into the data sample's metainfo when present.
        **kwargs: other ``Pack3DDetInputs`` arguments.
    """

    def __init__(self, keys: Sequence[str] = ('img', 'gt_bboxes_3d', 'gt_labels_3d'),
                 meta_keys: Sequence[str] = GAUSSIANLSS_META_KEYS, **kwargs) -> None:
        for k in keys:
            if k in _BEV_FIELDS:
                raise ValueError(f'{k!r} is packed into data_sample.gt_bev automatically; '
                                 'remove it from keys')
        super().__init__(keys=tuple(keys), meta_keys=tuple(meta_keys), **kwargs)

    def pack_single_results(self, results: dict) -> dict:
        packed = super().pack_single_results(results)
        fields = {}
        for key, (name, dtype) in _BEV_FIELDS.items():
            if key not in results:
                continue
            arr = np.ascontiguousarray(results[key])
            if key == 'gt_bev_offset':
                if arr.ndim != 4 or arr.shape[1] != 2:
                    raise ValueError(f"results['gt_bev_offset'] must be (G, 2, H, W), "
                                     f'got {arr.shape}')
                arr = arr.reshape(-1, *arr.shape[2:])
            elif arr.ndim != 3:
                raise ValueError(f'results[{key!r}] must be (C, H, W), got {arr.shape}')
            fields[name] = torch.from_numpy(arr).to(dtype)
        if fields:
            shapes = {k: tuple(v.shape[-2:]) for k, v in fields.items()}
            if len(set(shapes.values())) != 1:
                raise ValueError(f'BEV targets and map layers must share one grid, got {shapes}')
            packed['data_samples'].gt_bev = PixelData(**fields)
        if 'gt_depth' in results:
            depth = np.ascontiguousarray(results['gt_depth'], np.float32)
            if depth.ndim != 3:
                raise ValueError(f"results['gt_depth'] must be (N, fH, fW), got {depth.shape}")
            packed['data_samples'].gt_depth = torch.from_numpy(depth)
        return packed
