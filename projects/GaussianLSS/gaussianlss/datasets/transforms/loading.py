"""Loading stage: multi-view images with their camera matrices, and 3D annotations.

Why not mmdet3d's ``LoadMultiViewImageFromFiles``: it fails with an ``AttributeError`` on a
corrupt image (``None.shape``), names neither the camera nor the key when a calibration entry is
missing, and does not start the augmentation matrices. The output keys below are a superset of
its keys, so mmdet3d/BEVFusion transforms that follow it keep working.
"""
from __future__ import annotations

from typing import Sequence

import mmcv
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.datasets.transforms import LoadAnnotations3D
from mmdet3d.registry import TRANSFORMS
from mmengine.fileio import get

__all__ = ['LoadGaussianLSSMultiViewImages', 'LoadGaussianLSSAnnotations3D',
           'NUSCENES_CLASSES', 'CLASS_TO_CATEGORY']

NUSCENES_CLASSES = ('car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle',
                    'motorcycle', 'pedestrian', 'traffic_cone', 'barrier')

# A representative nuScenes category for each detection class, used only when an info file
# (e.g. one written by mmdet3d's own converter) carries no per-instance category name.
CLASS_TO_CATEGORY = {
    'car': 'vehicle.car', 'truck': 'vehicle.truck', 'trailer': 'vehicle.trailer',
    'bus': 'vehicle.bus.rigid', 'construction_vehicle': 'vehicle.construction',
    'bicycle': 'vehicle.bicycle', 'motorcycle': 'vehicle.motorcycle',
    'pedestrian': 'human.pedestrian.adult', 'traffic_cone': 'movable_object.trafficcone',
    'barrier': 'movable_object.barrier',
}


def _sample_name(results: dict) -> str:
    return str(results.get('token', results.get('sample_idx', '?')))


def _as_matrix4(value, key: str, cam: str, results: dict) -> np.ndarray:
    """A 3x3, 3x4 or 4x4 matrix padded to 4x4 float64 with a clear error otherwise."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f'calibration entry {key!r} of camera {cam!r} (sample '
                         f'{_sample_name(results)}) is not a numeric matrix: {err}') from err
    if m.ndim != 2 or m.shape not in ((3, 3), (3, 4), (4, 4)):
        raise ValueError(f'calibration entry {key!r} of camera {cam!r} (sample '
                         f'{_sample_name(results)}) must be 3x3, 3x4 or 4x4, got {m.shape}')
    if not np.isfinite(m).all():
        raise ValueError(f'calibration entry {key!r} of camera {cam!r} (sample '
                         f'{_sample_name(results)}) has non-finite values')
    out = np.eye(4)
    out[:m.shape[0], :m.shape[1]] = m
    return out


@TRANSFORMS.register_module()
class LoadGaussianLSSMultiViewImages(BaseTransform):
    """Load the camera images of one sample and set up its camera matrices.

    Reads ``results['images'][cam]`` (``img_path`` with the dataset's prefix already joined,
    ``cam2img`` 3x3, ``lidar2cam`` 4x4, as in mmdet3d v2 infos).

    Added keys:
        - ``img``: list of N (H, W, 3) uint8 arrays (float32 if ``to_float32``), channel order
          ``channel_order``.
        - ``filename``, ``cam_names``: lists of N image paths / camera names.
        - ``cam2img`` (N, 4, 4), ``lidar2cam`` (N, 4, 4), ``lidar2img`` (N, 4, 4)
          ``= cam2img @ lidar2cam``, ``cam2lidar`` (N, 4, 4), ``ori_cam2img``; float64.
        - ``img_aug_matrix`` (N, 4, 4) identity and ``lidar_aug_matrix`` (4, 4) identity, unless
          already present; the augmentation stages compose onto them.
        - ``img_shape``/``ori_shape``/``pad_shape`` (H, W) of the first view,
          ``ori_img_shapes`` list of N (H, W), ``scale_factor`` 1.0, ``num_views`` N,
          ``num_ref_frames`` 0.

    Args:
        camera_order: camera names in the order to stack them; None keeps the info's order.
        color_type: mmcv decode flag ('color', 'unchanged', ...).
        channel_order: 'bgr' (mmcv default; convert in the data preprocessor) or 'rgb'.
        to_float32: convert images to float32.
        backend_args: mmengine file backend arguments.

    Raises:
        KeyError: a camera or a calibration entry (``img_path``, ``cam2img``, ``lidar2cam``) is
            missing; the message names the camera, the key and the sample.
        FileNotFoundError: an image file does not exist (the message names it).
        OSError: an image cannot be decoded or is truncated (the message names it).
    """

    def __init__(self, camera_order: Sequence[str] | None = None, color_type: str = 'color',
                 channel_order: str = 'bgr', to_float32: bool = False,
                 backend_args: dict | None = None) -> None:
        if channel_order not in ('bgr', 'rgb'):
            raise ValueError(f"channel_order must be 'bgr' or 'rgb', got {channel_order!r}")
        self.camera_order = None if camera_order is None else list(camera_order)
        self.color_type = color_type
        self.channel_order = channel_order
        self.to_float32 = to_float32
        self.backend_args = backend_args

    def _read(self, path: str, cam: str) -> np.ndarray:
        try:
            content = get(path, backend_args=self.backend_args)
        except FileNotFoundError as err:
            raise FileNotFoundError(f'image file of camera {cam!r} not found: {path}') from err
        # cv2 decodes a truncated JPEG without complaint (grey lower part); catch the missing
        # end-of-image marker ourselves.
        if content[:2] == b'\xff\xd8' and not content.rstrip(b'\x00').endswith(b'\xff\xd9'):
            raise OSError(f'image file of camera {cam!r} is truncated (no JPEG end marker): '
                          f'{path}')
        img = mmcv.imfrombytes(content, flag=self.color_type,
                               channel_order=self.channel_order)
        if img is None:
            raise OSError(f'image file of camera {cam!r} cannot be decoded (corrupt or not an '
                          f'image): {path}')
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        return img

    def transform(self, results: dict) -> dict:
        images = results.get('images')
        if not isinstance(images, dict) or not images:
            raise KeyError(f"results['images'] (per-camera dict) is missing or empty for sample "
                           f'{_sample_name(results)}')
        cams = self.camera_order if self.camera_order is not None else list(images)
        imgs, paths, cam2img, lidar2cam, shapes = [], [], [], [], []
        for cam in cams:
            if cam not in images:
                raise KeyError(f"camera {cam!r} is missing from results['images'] of sample "
                               f'{_sample_name(results)}; present: {sorted(images)}')
            item = images[cam]
            for key in ('img_path', 'cam2img', 'lidar2cam'):
                if key not in item or item[key] is None:
                    raise KeyError(f'calibration entry {key!r} is missing for camera {cam!r} '
                                   f'of sample {_sample_name(results)}')
            k = _as_matrix4(item['cam2img'], 'cam2img', cam, results)
            e = _as_matrix4(item['lidar2cam'], 'lidar2cam', cam, results)
            img = self._read(str(item['img_path']), cam)
            if self.to_float32:
                img = img.astype(np.float32)
            imgs.append(img)
            paths.append(str(item['img_path']))
            cam2img.append(k)
            lidar2cam.append(e)
            shapes.append(tuple(img.shape[:2]))
        cam2img_a = np.stack(cam2img)
        lidar2cam_a = np.stack(lidar2cam)
        n = len(cams)
        results['img'] = imgs
        results['filename'] = paths
        results['cam_names'] = list(cams)
        results['cam2img'] = cam2img_a
        results['ori_cam2img'] = cam2img_a.copy()
        results['lidar2cam'] = lidar2cam_a
        results['lidar2img'] = cam2img_a @ lidar2cam_a
        results['cam2lidar'] = np.linalg.inv(lidar2cam_a)
        if 'img_aug_matrix' not in results:
            results['img_aug_matrix'] = np.tile(np.eye(4), (n, 1, 1))
        if 'lidar_aug_matrix' not in results:
            results['lidar_aug_matrix'] = np.eye(4)
        results['ori_img_shapes'] = shapes
        results['img_shape'] = shapes[0]
        results['ori_shape'] = shapes[0]
        results['pad_shape'] = shapes[0]
        results['scale_factor'] = 1.0
        results['num_views'] = n
        results['num_ref_frames'] = 0
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(camera_order={self.camera_order}, '
                f'color_type={self.color_type!r}, channel_order={self.channel_order!r}, '
                f'to_float32={self.to_float32})')


@TRANSFORMS.register_module()
class LoadGaussianLSSAnnotations3D(LoadAnnotations3D):
    """mmdet3d's ``LoadAnnotations3D`` plus the per-box fields the BEV targets need.

    Added keys (one entry per box of ``gt_bboxes_3d``, same order):
        - ``gt_visibility``: (M,) int64 nuScenes visibility token 1-4 (0 = unknown).
        - ``gt_category_names``: (M,) str full nuScenes category names
          (e.g. ``'vehicle.emergency.police'``).

    They come from the ``visibility``/``category_name`` instance keys that
    ``tools/dataset_converters/create_data.py`` writes (and
    :class:`GaussianLSSNuScenesDataset` carries into ``ann_info``).

    Args:
        require_bev_meta: raise if the infos lack ``visibility``/``category_name``. If False,
            missing visibility becomes ``default_visibility`` and missing category names are
            derived from ``gt_labels_3d`` via :data:`CLASS_TO_CATEGORY` (boxes with label -1
            then get ``'unknown'`` and fall in no BEV class).
        default_visibility: visibility used when ``require_bev_meta`` is False and the infos
            have none.
        classes: class names indexing ``gt_labels_3d`` (for the fallback above).
        **kwargs: ``LoadAnnotations3D`` arguments (default ``with_bbox_3d=True``,
            ``with_label_3d=True``).
    """

    def __init__(self, require_bev_meta: bool = True, default_visibility: int = 4,
                 classes: Sequence[str] = NUSCENES_CLASSES, **kwargs) -> None:
        kwargs.setdefault('with_bbox_3d', True)
        kwargs.setdefault('with_label_3d', True)
        super().__init__(**kwargs)
        if not 0 <= int(default_visibility) <= 4:
            raise ValueError(f'default_visibility must be in 0..4, got {default_visibility}')
        self.require_bev_meta = require_bev_meta
        self.default_visibility = int(default_visibility)
        self.classes = tuple(classes)

    def transform(self, results: dict) -> dict:
        if 'ann_info' not in results:
            raise KeyError(f"results has no 'ann_info' (sample {_sample_name(results)}); in test "
                           'mode use GaussianLSSNuScenesDataset (with_ann_in_test=True)')
        results = super().transform(results)
        ann = results['ann_info']
        n = len(results['gt_bboxes_3d'])
        vis = ann.get('visibility')
        names = ann.get('category_name')
        if self.require_bev_meta and (vis is None or names is None):
            missing = [k for k, v in (('visibility', vis), ('category_name', names)) if v is None]
            raise KeyError(f'instance keys {missing} are missing from the infos of sample '
                           f'{_sample_name(results)}; regenerate the info files with '
                           '`python tools/dataset_converters/create_data.py nuscenes ...` or set '
                           'require_bev_meta=False')
        if vis is None:
            vis = np.full(n, self.default_visibility, dtype=np.int64)
        if names is None:
            labels = np.asarray(results.get('gt_labels_3d', np.full(n, -1)))
            names = np.array([CLASS_TO_CATEGORY.get(self.classes[lb], 'unknown')
                              if 0 <= lb < len(self.classes) else 'unknown' for lb in labels])
        vis = np.asarray(vis, dtype=np.int64).reshape(-1)
        names = np.asarray(names).reshape(-1).astype(str)
        if len(vis) != n or len(names) != n:
            raise ValueError(f'{n} boxes but {len(vis)} visibility and {len(names)} category '
                             f'entries in sample {_sample_name(results)}')
        results['gt_visibility'] = vis
        results['gt_category_names'] = names
        return results
