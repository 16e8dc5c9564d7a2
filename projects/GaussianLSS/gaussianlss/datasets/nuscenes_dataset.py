"""nuScenes dataset for GaussianLSS: mmdet3d's ``NuScenesDataset`` plus the BEV-target keys."""
from __future__ import annotations

import logging
import os
import os.path as osp

import numpy as np
from mmdet3d.datasets import NuScenesDataset
from mmdet3d.registry import DATASETS
from mmengine.logging import print_log

from .nuscenes_converter import NUSCENES_CAMERAS
from .seeded_samples import SeededSamplesMixin

__all__ = ['GaussianLSSNuScenesDataset']

_DEFAULT_PREFIX = dict(pts='samples/LIDAR_TOP', sweeps='sweeps/LIDAR_TOP', img='',
                       **{cam: f'samples/{cam}' for cam in NUSCENES_CAMERAS})

# Keys that tools/dataset_converters/create_data.py adds to mmdet3d's infos (per sample / per
# instance).
GAUSSIANLSS_SAMPLE_KEYS = ('map_location', 'scene_token')
GAUSSIANLSS_INSTANCE_KEYS = ('visibility', 'category_name')
# What an unreadable sample raises in the pipeline (missing/corrupt file: OSError; missing
# camera or key: KeyError; malformed calibration or file content: ValueError). Other
# exceptions (TypeError, RuntimeError, ...) are bugs and stop the run even with
# skip_bad_samples.
SAMPLE_READ_ERRORS = (OSError, KeyError, ValueError)
# Metainfo key of a data sample that carries the samples skipped before it was drawn.
SKIPPED_SAMPLES_KEY = 'skipped_samples'


def create_data_command(data_root: str, version: str | None, ann_file: str) -> str:
    """The tools/dataset_converters/create_data.py command that writes ``ann_file`` under
    ``data_root``."""
    name = osp.basename(str(ann_file))
    tag = name.split('_infos_')[0] if '_infos_' in name else 'nuscenes'
    return (f'python tools/dataset_converters/create_data.py nuscenes '
            f'--root-path {data_root or "<root>"} '
            f'--version {version or "<v1.0-trainval|v1.0-mini>"} --extra-tag {tag}')


def with_context(err: BaseException, context: str) -> BaseException:
    """``err`` as the same exception type with ``context`` in front of its message, or ``err``
    itself when its type cannot be built from one message (e.g. ``JSONDecodeError``)."""
    text = err.args[0] if len(err.args) == 1 and isinstance(err.args[0], str) else str(err)
    try:
        return type(err)(f'{context}: {text}')
    except Exception:  # noqa: BLE001  (exception types with other constructors)
        return err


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
    * The extra instance keys written by ``tools/dataset_converters/create_data.py``
      (``visibility``, ``category_name``) reach ``ann_info`` as arrays filtered like the
      boxes, and the per-sample ``map_location``/``scene_token`` pass into the pipeline
      unchanged (mmdet3d copies every info key). Samples without boxes get empty arrays for both.
    * Defaults for camera-only use: ``modality`` camera only, ``data_prefix`` with the six
      ``samples/CAM_*`` folders.
    * ``metainfo['version']`` comes from the info file
      (``tools/dataset_converters/create_data.py`` writes the nuScenes version there) unless
      the config's ``metainfo`` sets it. mmdet3d keeps its class default 'v1.0-trainval'
      instead, so ``NuScenesMetric`` (which picks the devkit split from it: 'v1.0-mini' ->
      mini_val, 'v1.0-trainval' -> val) would look for v1.0-trainval tables in a v1.0-mini
      (or synthetic) dataset.
    * An index from ``GaussianLSSSeededSampler`` seeds the sample's random augmentation
      (``SeededSamplesMixin``, datasets/seeded_samples.py), for exact resumes.

    Checks of the info file at construction (each stops with the file, the key and the
    ``tools/dataset_converters/create_data.py`` command that writes a correct one):

    * the file cannot be read, or is not an mmdet3d v2 info file (e.g. the legacy
      ``infos``/``metadata`` format of mmdet3d < 1.0);
    * ``require_gaussianlss_keys``: a sample lacks ``map_location``/``scene_token`` or an
      instance ``visibility``/``category_name`` (infos of mmdet3d's own converter);
    * the file's nuScenes version differs from ``metainfo['version']`` of the config, or
      ``data_root`` holds version folders (``v1.0-*``) but not the file's (infos of another
      dataset version: the metric would evaluate against the wrong tables).

    With ``skip_bad_samples`` (training only, off by default) a sample whose pipeline raises
    one of :data:`SAMPLE_READ_ERRORS` (missing or corrupt image, missing camera, ...) is
    logged with its index, token and the error, and mmengine's refetch draws another one
    (``BaseDataset.__getitem__``: ``_rand_another``, at most ``max_refetch`` in a row). The
    skipped samples travel in the metainfo of the next sample delivered
    (``skipped_samples``: list of dicts with ``index``, ``token``, ``error``), so that
    ``GaussianLSSSkippedSamplesHook`` can count them in the main process whatever the
    dataloader workers. Off, the first unreadable sample stops the run with the same error,
    its message prefixed with the sample.

    Args:
        keep_empty_boxes: keep boxes without points (see above).
        with_ann_in_test: parse annotations in test mode (see above).
        require_gaussianlss_keys: stop on infos without the keys of
            ``tools/dataset_converters/create_data.py`` (see above). False accepts mmdet3d's
            own infos; then ``LoadGaussianLSSAnnotations3D`` needs ``require_bev_meta=False``
            and ``GaussianLSSMapLayers`` cannot be used.
        skip_bad_samples: skip unreadable training samples (see above).
        **kwargs: ``NuScenesDataset`` arguments.
    """

    def __init__(self, *args, keep_empty_boxes: bool = False, with_ann_in_test: bool = True,
                 require_gaussianlss_keys: bool = True, skip_bad_samples: bool = False,
                 **kwargs) -> None:
        self.keep_empty_boxes = bool(keep_empty_boxes)
        self.with_ann_in_test = bool(with_ann_in_test)
        self.require_gaussianlss_keys = bool(require_gaussianlss_keys)
        self.skip_bad_samples = bool(skip_bad_samples)
        if self.skip_bad_samples and kwargs.get('test_mode', False):
            raise ValueError('skip_bad_samples applies to training datasets only: a test/val '
                             'dataset must deliver every sample to its metric')
        # samples skipped since the last delivered one (this process: each dataloader worker
        # has its own)
        self._pending_skips: list[dict] = []
        self._version_from_config = 'version' in (kwargs.get('metainfo') or {})
        kwargs.setdefault('modality', dict(use_camera=True, use_lidar=False))
        kwargs.setdefault('data_prefix', dict(_DEFAULT_PREFIX))
        super().__init__(*args, **kwargs)

    def load_data_list(self) -> list[dict]:
        # mmengine lets the info file's metainfo fill only keys that are still unset; drop the
        # version (the class default, or the config's) so that the file's is read, then check
        # it against the config's and restore the config's or the default.
        config_version = self._metainfo.pop('version', None)
        try:
            data_list = super().load_data_list()
        except (OSError, ValueError, TypeError, KeyError) as err:
            cmd = create_data_command(
                self.data_root, config_version if self._version_from_config else None,
                self.ann_file)
            raise with_context(err, f'info file {self.ann_file} cannot be loaded as mmdet3d v2 '
                                    f'nuScenes infos (make it with `{cmd}`)') from err
        file_version = self._metainfo.get('version')
        self._check_version(file_version, config_version if self._version_from_config else None)
        if self.require_gaussianlss_keys:
            self._check_gaussianlss_keys(data_list, file_version)
        if config_version is not None and (self._version_from_config or file_version is None):
            self._metainfo['version'] = config_version
        return data_list

    def _check_version(self, file_version: str | None, config_version: str | None) -> None:
        """Stop on infos of another nuScenes version than the config's or the data root's."""
        if file_version is None:
            return
        if config_version is not None and file_version != config_version:
            raise ValueError(
                f"info file {self.ann_file} was made from nuScenes {file_version} but the config "
                f"expects {config_version} (dataset metainfo['version']); make the "
                f'{config_version} infos with '
                f'`{create_data_command(self.data_root, config_version, self.ann_file)}`')
        root = self.data_root
        if root and osp.isdir(root):
            versions = sorted(d for d in os.listdir(root)
                              if d.startswith('v1.0-') and osp.isdir(osp.join(root, d)))
            if versions and file_version not in versions:
                raise ValueError(
                    f'info file {self.ann_file} was made from nuScenes {file_version}, but the '
                    f'data root {root} holds {versions} and no {file_version}/ (infos of '
                    'another dataset version); make them from this root with '
                    f'`{create_data_command(root, versions[0], self.ann_file)}`')

    def _check_gaussianlss_keys(self, data_list: list[dict], version: str | None) -> None:
        """Stop on infos without the per-sample/per-instance keys of
        tools/dataset_converters/create_data.py."""
        for index, info in enumerate(data_list):
            missing = [k for k in GAUSSIANLSS_SAMPLE_KEYS if k not in info]
            missing += [f'instances[*][{k!r}]' for k in GAUSSIANLSS_INSTANCE_KEYS
                        if any(k not in inst for inst in info.get('instances') or [])]
            if missing:
                cmd = create_data_command(self.data_root, version, self.ann_file)
                raise KeyError(
                    f'info file {self.ann_file} lacks {", ".join(missing)} (sample {index}, '
                    f"token {info.get('token', '?')}): it was not made by this project's "
                    f'tools/dataset_converters/create_data.py (mmdet3d\'s own converter drops '
                    f'these keys); '
                    f'regenerate it with `{cmd}`, or set the dataset\'s '
                    'require_gaussianlss_keys=False (then LoadGaussianLSSAnnotations3D needs '
                    'require_bev_meta=False and GaussianLSSMapLayers cannot run)')

    def prepare_data(self, index: int):
        try:
            data = super().prepare_data(index)
        except SAMPLE_READ_ERRORS as err:
            info = self.get_data_info(index)
            where = f"sample {index} (token {info.get('token', '?')}) of {self.ann_file}"
            if not self.skip_bad_samples:
                raise with_context(err, where) from err
            self._skip(index, info, err)
            return None  # BaseDataset.__getitem__ draws another sample
        if data is not None and self._pending_skips:
            if 'data_samples' in data:  # packed (PackGaussianLSSInputs/Pack3DDetInputs)
                data['data_samples'].set_metainfo({SKIPPED_SAMPLES_KEY: self._pending_skips})
            else:
                data[SKIPPED_SAMPLES_KEY] = self._pending_skips
            self._pending_skips = []
        return data

    def _skip(self, index: int, info: dict, err: BaseException) -> None:
        self._pending_skips.append(dict(index=index, token=str(info.get('token', '?')),
                                        error=f'{type(err).__name__}: {err}'))
        n = len(self._pending_skips)
        if n > self.max_refetch:
            raise RuntimeError(
                f'skip_bad_samples: {n} samples in a row could not be read (max_refetch='
                f'{self.max_refetch}); the data root or the pipeline is wrong, not single '
                f'files. Last: sample {index}: {type(err).__name__}: {err}')
        print_log(f'skip_bad_samples: sample {index} (token {info.get("token", "?")}) cannot be '
                  f'read, drawing another one: {type(err).__name__}: {err}', logger='current',
                  level=logging.WARNING)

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
