"""nuScenes dataset for GaussianLSS: mmdet3d's ``NuScenesDataset`` plus the BEV-target keys."""
from __future__ import annotations

import numpy as np
from mmdet3d.datasets import NuScenesDataset
from mmdet3d.registry import DATASETS

from .nuscenes_converter import NUSCENES_CAMERAS
from .seeded_samples import SeededSamplesMixin

__all__ = ['GaussianLSSNuScenesDataset']

_DEFAULT_PREFIX = dict(pts='samples/LIDAR_TOP', sweeps='sweeps/LIDAR_TOP', img='',
                       **{cam: f'samples/{cam}' for cam in NUSCENES_CAMERAS})


@DATASETS.register_module()
class GaussianLSSNuScenesDataset(SeededSamplesMixin, NuScenesDataset):
    """``NuScenesDataset`` that feeds the BEV-target stages.

    What it changes:

    * ``keep_empty_boxes=True`` keeps boxes without LiDAR/radar points. mmdet3d drops them
      (``num_lidar_pts > 0``, or ``bbox_3d_isvalid`` with ``use_valid_flag``), which suits
      LiDAR detection; the camera BEV segmentation targets of CVT/GaussianLSS use every
      annotated box and filter by visibility instead.
    * ``with_ann_in_test=True`` parses ``ann_info`` in test mode too, so the test pipeline can
      build BEV targets for the segmentation metrics (mmdet3d only fills ``eval_ann_info``).
    * The extra instance keys written by ``tools/create_data.py`` (``visibility``,
      ``category_name``) reach ``ann_info`` as arrays filtered like the boxes, and the
      per-sample ``map_location``/``scene_token`` pass into the pipeline unchanged (mmdet3d
      copies every info key). Samples without boxes get empty arrays for both.
    * Defaults for camera-only use: ``modality`` camera only, ``data_prefix`` with the six
      ``samples/CAM_*`` folders.
    * ``metainfo['version']`` comes from the info file (``tools/create_data.py`` writes the
      nuScenes version there) unless the config's ``metainfo`` sets it. mmdet3d keeps its
      class default 'v1.0-trainval' instead, so ``NuScenesMetric`` (which picks the devkit
      split from it: 'v1.0-mini' -> mini_val, 'v1.0-trainval' -> val) would look for
      v1.0-trainval tables in a v1.0-mini (or synthetic) dataset.
    * An index from ``GaussianLSSSeededSampler`` seeds the sample's random augmentation
      (``SeededSamplesMixin``, datasets/seeded_samples.py), for exact resumes.

    Args:
        keep_empty_boxes: keep boxes without points (see above).
        with_ann_in_test: parse annotations in test mode (see above).
        **kwargs: ``NuScenesDataset`` arguments.
    """

    def __init__(self, *args, keep_empty_boxes: bool = False, with_ann_in_test: bool = True,
                 **kwargs) -> None:
        self.keep_empty_boxes = bool(keep_empty_boxes)
        self.with_ann_in_test = bool(with_ann_in_test)
        self._version_from_config = 'version' in (kwargs.get('metainfo') or {})
        kwargs.setdefault('modality', dict(use_camera=True, use_lidar=False))
        kwargs.setdefault('data_prefix', dict(_DEFAULT_PREFIX))
        super().__init__(*args, **kwargs)

    def load_data_list(self) -> list[dict]:
        # mmengine lets the info file's metainfo fill only keys that are still unset; drop the
        # class default version so the file's (the real one) wins, and restore it otherwise.
        default = self._metainfo.get('version')
        if not self._version_from_config:
            self._metainfo.pop('version', None)
        data_list = super().load_data_list()
        if default is not None:
            self._metainfo.setdefault('version', default)
        return data_list

    def _filter_with_mask(self, ann_info: dict) -> dict:
        if self.keep_empty_boxes:
            return ann_info
        return super()._filter_with_mask(ann_info)

    def parse_ann_info(self, info: dict) -> dict:
        ann_info = super().parse_ann_info(info)
        n = len(ann_info['gt_bboxes_3d'])
        if n == 0:
            ann_info.setdefault('visibility', np.zeros(0, dtype=np.int64))
            ann_info.setdefault('category_name', np.zeros(0, dtype='<U1'))
        return ann_info

    def parse_data_info(self, info: dict) -> dict:
        info = super().parse_data_info(info)
        if self.test_mode and self.with_ann_in_test and 'ann_info' not in info:
            info['ann_info'] = (info['eval_ann_info'] if 'eval_ann_info' in info
                                else self.parse_ann_info(info))
        return info
