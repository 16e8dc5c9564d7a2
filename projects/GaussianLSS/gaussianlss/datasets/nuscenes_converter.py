"""nuScenes -> mmdet3d v2 info files (``metainfo`` + ``data_list``, info_version 1.1).

The info content is made by mmdet3d 1.4's own converter, which the pip wheel ships under
``mmdet3d/.mim/tools/dataset_converters`` (not importable as a package): its
``nuscenes_converter._fill_trainval_infos`` builds the legacy infos and
``update_infos_to_v2.update_nuscenes_infos`` rewrites them into the v2 format with
``cam_instances``. We load both files as private modules, hand them one ``NuScenes`` object (the
v2 step hard-codes ``./data/nuscenes`` as the root, which we override) and run them in a
temporary folder. Before that we check the inputs so that a wrong root, version folder,
missing sensor file or missing map expansion fails with the path and what to download.

Per sample mmdet3d writes ``sample_idx, token, timestamp, ego2global, lidar_points
(num_pts_feats, lidar_path, lidar2ego), images[CAM_*] (img_path, cam2img, sample_data_token,
timestamp, cam2ego, lidar2cam), lidar_sweeps`` (absent without sweeps), ``instances``
(``bbox_3d`` = x, y, z, l, w, h, yaw in the LiDAR frame with (x, y, z) the geometric centre,
``bbox_label``, ``bbox_label_3d`` (-1 = not a detection class), ``velocity``, ``num_lidar_pts``,
``num_radar_pts``, ``bbox_3d_isvalid``) and ``cam_instances``. We then add what GaussianLSS
needs and mmdet3d drops::

    instances[i]['visibility']     int, nuScenes visibility token 1-4 (0 if empty)
    instances[i]['category_name']  str, full nuScenes category (e.g. 'vehicle.emergency.police')
    info['map_location']           str, location of the sample's log (= map-expansion file name)
    info['scene_token']            str

``instances`` follow the order of ``sample['anns']`` (mmdet3d's order), which is how the extra
keys are matched.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import os
import os.path as osp
import tempfile
from pathlib import Path
from types import ModuleType
from typing import Iterable

import numpy as np

__all__ = ['create_nuscenes_infos', 'NUSCENES_CAMERAS', 'NUSCENES_CLASSES', 'check_nuscenes_root']

NUSCENES_CAMERAS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK',
                    'CAM_BACK_LEFT', 'CAM_BACK_RIGHT')
NUSCENES_CLASSES = ('car', 'truck', 'trailer', 'bus', 'construction_vehicle', 'bicycle',
                    'motorcycle', 'pedestrian', 'traffic_cone', 'barrier')
VERSIONS = ('v1.0-trainval', 'v1.0-test', 'v1.0-mini')
_TABLES = ('attribute', 'calibrated_sensor', 'category', 'ego_pose', 'instance', 'log', 'map',
           'sample', 'sample_annotation', 'sample_data', 'scene', 'sensor', 'visibility')
_DOWNLOAD = 'https://www.nuscenes.org/download'


def check_nuscenes_root(root_path: str | Path, version: str) -> Path:
    """Check that ``root_path/version`` holds the nuScenes tables; return the version folder.

    Raises:
        ValueError: unknown version.
        FileNotFoundError: missing root, version folder or table, naming the path and what to
            download.
    """
    if version not in VERSIONS:
        raise ValueError(f'version must be one of {VERSIONS}, got {version!r}')
    root = Path(root_path)
    if not root.is_dir():
        raise FileNotFoundError(f'nuScenes root {root} does not exist; download nuScenes from '
                                f'{_DOWNLOAD} and extract it there (or pass --root-path)')
    vdir = root / version
    if not vdir.is_dir():
        found = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name.startswith('v1.0'))
        raise FileNotFoundError(
            f'version folder {vdir} does not exist (version folders under {root}: '
            f'{found or "none"}); download the "{version}" metadata from {_DOWNLOAD} '
            f'and extract it into {root}, or pass the matching --version')
    for table in _TABLES:
        if not (vdir / f'{table}.json').is_file():
            raise FileNotFoundError(f'nuScenes table {vdir / (table + ".json")} is missing; '
                                    f're-extract the "{version}" metadata from {_DOWNLOAD}')
    return vdir


def _splits(version: str) -> tuple[list[str], list[str]]:
    from nuscenes.utils import splits

    if version == 'v1.0-trainval':
        return list(splits.train), list(splits.val)
    if version == 'v1.0-test':
        return list(splits.test), []
    return list(splits.mini_train), list(splits.mini_val)


def _load_mmdet3d_tool(name: str) -> ModuleType:
    """Load ``mmdet3d/.mim/tools/dataset_converters/<name>.py`` as a private module."""
    import mmdet3d

    path = Path(mmdet3d.__file__).parent / '.mim' / 'tools' / 'dataset_converters' / f'{name}.py'
    if not path.is_file():
        raise FileNotFoundError(f"mmdet3d's converter {path} is missing; reinstall mmdet3d 1.4 "
                                '(the pip wheel ships tools/ under mmdet3d/.mim)')
    spec = importlib.util.spec_from_file_location(f'_gaussianlss_mmdet3d_{name}', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_sensor_files(nusc, sample_tokens: Iterable[str], root: Path) -> None:
    """Fail on the first missing keyframe LiDAR/camera file, naming it."""
    for token in sample_tokens:
        sample = nusc.get('sample', token)
        for channel in ('LIDAR_TOP',) + NUSCENES_CAMERAS:
            if channel not in sample['data']:
                raise KeyError(f'sample {token} has no {channel} sample_data in '
                               f'{root / nusc.version}/sample_data.json')
            path = nusc.get_sample_data_path(sample['data'][channel])
            if not osp.isfile(path):
                raise FileNotFoundError(
                    f'{channel} file {path} does not exist; download the nuScenes sensor blobs '
                    f'(samples/, sweeps/) of {nusc.version} from {_DOWNLOAD} and extract them '
                    f'into {root}')
            if channel != 'LIDAR_TOP':
                cs = nusc.get('calibrated_sensor',
                              nusc.get('sample_data', sample['data'][channel])
                              ['calibrated_sensor_token'])
                if np.asarray(cs.get('camera_intrinsic') or []).shape != (3, 3):
                    raise ValueError(f"calibrated_sensor {cs['token']} ({channel}) has no 3x3 "
                                     'camera_intrinsic in '
                                     f'{root / nusc.version}/calibrated_sensor.json')


def create_nuscenes_infos(root_path: str | Path, version: str = 'v1.0-trainval',
                          out_dir: str | Path | None = None, info_prefix: str = 'nuscenes',
                          max_sweeps: int = 10, check_maps: bool = True,
                          verbose: bool = True) -> dict[str, Path]:
    """Write ``<info_prefix>_infos_{train,val}.pkl`` (``_test.pkl`` for v1.0-test).

    Splits (mmdet3d's): the devkit's train/val (v1.0-trainval), mini_train/mini_val
    (v1.0-mini), test (v1.0-test, no annotations). Samples are in the order of the devkit's
    sample table, ``sample_idx`` counting within each split file.

    Args:
        root_path: nuScenes root (holding ``<version>/``, ``samples/``, ``sweeps/``, ``maps/``).
        version: 'v1.0-trainval', 'v1.0-mini' or 'v1.0-test'.
        out_dir: output folder (default ``root_path``).
        info_prefix: file-name prefix (``--extra-tag``).
        max_sweeps: number of previous LiDAR sweeps listed per sample.
        check_maps: require ``maps/expansion/<location>.json`` for every location used.
        verbose: print progress (mmdet3d's converter prints its own progress regardless).

    Returns:
        split name -> path of the written pkl.

    Raises:
        FileNotFoundError: missing root, version folder/table, keyframe sensor file or map
            expansion file, naming the path and what to download.
    """
    import mmengine
    from nuscenes.nuscenes import NuScenes

    root = Path(root_path)
    check_nuscenes_root(root, version)
    if max_sweeps < 0:
        raise ValueError(f'max_sweeps must be >= 0, got {max_sweeps}')
    out = Path(out_dir) if out_dir is not None else root
    out.mkdir(parents=True, exist_ok=True)
    nusc = NuScenes(version=version, dataroot=str(root), verbose=verbose)
    test = version == 'v1.0-test'
    train_names, val_names = _splits(version)
    by_name = {s['name']: s['token'] for s in nusc.scene}
    train_scenes = {by_name[n] for n in train_names if n in by_name}
    val_scenes = {by_name[n] for n in val_names if n in by_name}
    if not train_scenes and not val_scenes:
        raise ValueError(f'none of the {version} split scenes (e.g. {train_names[:3]}) is in '
                         f'{root / version}/scene.json (it has {sorted(by_name)[:5]} ...)')
    used = [s for s in nusc.sample if s['scene_token'] in train_scenes | val_scenes]
    _check_sensor_files(nusc, [s['token'] for s in used], root)
    location = {s['token']: nusc.get('log', s['log_token'])['location'] for s in nusc.scene}
    if check_maps:
        for loc in sorted({location[s['scene_token']] for s in used}):
            path = root / 'maps' / 'expansion' / f'{loc}.json'
            if not path.is_file():
                raise FileNotFoundError(
                    f'map expansion file {path} is missing; download the nuScenes map expansion '
                    f'(nuScenes-map-expansion-v1.3.zip) from {_DOWNLOAD} and extract it into '
                    f'{root / "maps"} (or pass --no-map-check)')

    legacy = _load_mmdet3d_tool('nuscenes_converter')
    to_v2 = _load_mmdet3d_tool('update_infos_to_v2')
    # The v2 step builds NuScenes(dataroot='./data/nuscenes'); give it ours instead.
    to_v2.NuScenes = lambda *args, **kwargs: nusc
    train_infos, val_infos = legacy._fill_trainval_infos(
        nusc, train_scenes, val_scenes, test, max_sweeps=max_sweeps)
    # mmdet3d sends every sample not in a train scene to val; keep only the val split's.
    val_infos = [i for i in val_infos
                 if nusc.get('sample', i['token'])['scene_token'] in val_scenes]
    if test:
        for info in train_infos:
            # mmdet3d's v2 step expects annotations; test samples have none.
            info.update(gt_boxes=np.zeros((0, 7)), gt_names=np.array([]),
                        gt_velocity=np.zeros((0, 2)), num_lidar_pts=np.zeros(0, np.int64),
                        num_radar_pts=np.zeros(0, np.int64), valid_flag=np.zeros(0, bool))
        parts = {'test': train_infos}
    else:
        parts = {'train': train_infos, 'val': val_infos}

    written = {}
    with tempfile.TemporaryDirectory() as tmp:
        for split, infos in parts.items():
            name = f'{info_prefix}_infos_{split}.pkl'
            legacy_path = osp.join(tmp, 'legacy', name)
            os.makedirs(osp.dirname(legacy_path), exist_ok=True)
            mmengine.dump(dict(infos=infos, metadata=dict(version=version)), legacy_path)
            with contextlib.redirect_stdout(io.StringIO()) if not verbose else \
                    contextlib.nullcontext():
                to_v2.update_nuscenes_infos(pkl_path=legacy_path, out_dir=tmp)
            data = mmengine.load(osp.join(tmp, name))
            _add_gaussianlss_keys(nusc, data['data_list'], location)
            path = out / name
            mmengine.dump(data, str(path), 'pkl')
            written[split] = path
            if verbose:
                print(f'{split}: {len(data["data_list"])} samples -> {path}')
    return written


def _add_gaussianlss_keys(nusc, data_list: list[dict], location: dict[str, str]) -> None:
    """Add per-instance visibility/category name and per-sample map location/scene token."""
    for info in data_list:
        sample = nusc.get('sample', info['token'])
        anns = [nusc.get('sample_annotation', t) for t in sample['anns']]
        instances = info.get('instances', [])
        if len(anns) != len(instances):
            raise RuntimeError(f"sample {info['token']}: {len(instances)} instances written for "
                               f'{len(anns)} annotations; cannot attach visibility')
        for inst, ann in zip(instances, anns):
            vis = str(ann.get('visibility_token', ''))
            inst['visibility'] = int(vis) if vis.isdigit() else 0
            inst['category_name'] = ann['category_name']
        info['map_location'] = location[sample['scene_token']]
        info['scene_token'] = sample['scene_token']
