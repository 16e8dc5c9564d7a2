"""Faults of the data of a long run, each with the message the user sees (docs/reliability.md):
unreadable images, a missing camera, missing/corrupt map and sweep files, info files of
another format, version or converter, samples without boxes, and ``skip_bad_samples``.

Each test corrupts a copy of the tiny synthetic set in ``tmp_path``, never the shared one.
"""
from __future__ import annotations

import copy
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
SEG_CFG = REPO / 'configs' / 'quickstart' / 'gaussianlss_quickstart_cpu.py'
DET_CFG = REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'
MAP_CFG = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_bevdet_vehicle-map_nus.py'
MINI_CFG = REPO / 'configs' / 'detection' / 'gaussianlss_r50_256x704_bevdet_nus-mini.py'
TRAIN = 'nuscenes_infos_train.pkl'


@pytest.fixture
def root(tiny_nuscenes_root, tmp_path) -> Path:
    """A private copy of the tiny set (4 MB) that the test may corrupt."""
    return Path(shutil.copytree(tiny_nuscenes_root, tmp_path / 'nus'))


def _infos(root: Path, name: str = TRAIN) -> dict:
    return pickle.loads((root / name).read_bytes())


def _write_infos(root: Path, data: dict, name: str = TRAIN) -> None:
    (root / name).write_bytes(pickle.dumps(data))


def _image(root: Path, index: int = 0, cam: str = 'CAM_FRONT') -> Path:
    info = _infos(root)['data_list'][index]
    return root / 'samples' / cam / info['images'][cam]['img_path']


def _dataset(root: Path, cfg_path: Path = SEG_CFG, split: str = 'train', **overrides):
    from mmdet3d.registry import DATASETS

    cfg = Config.fromfile(str(cfg_path))
    ds = copy.deepcopy(cfg[f'{split}_dataloader'].dataset)
    ds.data_root = str(root) + '/'
    ds.ann_file = f'nuscenes_infos_{split if split == "train" else "val"}.pkl'
    for stage in ds.pipeline:
        if 'data_root' in stage:  # GaussianLSSMapLayers reads the map files itself
            stage.data_root = ds.data_root
    ds.update(overrides)
    return DATASETS.build(ds)


# -- images and cameras ---------------------------------------------------------------------
def _corrupt(path: Path, how: str) -> None:
    if how == 'missing':
        path.unlink()
    elif how == 'garbage':
        path.write_bytes(b'not an image' * 64)
    else:  # truncated JPEG: cv2 would decode it with a grey lower half
        data = path.read_bytes()
        path.write_bytes(data[:len(data) // 2])


@pytest.mark.parametrize('how, error, what', [
    ('missing', FileNotFoundError, 'not found'),
    ('garbage', OSError, 'cannot be decoded'),
    ('truncated', OSError, 'truncated'),
])
def test_unreadable_image_names_sample_camera_and_file(root, how, error, what):
    path = _image(root)
    _corrupt(path, how)
    ds = _dataset(root)
    token = ds.get_data_info(0)['token']
    with pytest.raises(error) as info:
        ds[0]
    msg = str(info.value)
    assert f'sample 0 (token {token})' in msg and TRAIN in msg
    assert "camera 'CAM_FRONT'" in msg and what in msg and str(path) in msg


def test_camera_missing_from_a_sample(root):
    data = _infos(root)
    del data['data_list'][1]['images']['CAM_BACK']
    _write_infos(root, data)
    ds = _dataset(root)
    ds[0]  # the other samples are fine
    with pytest.raises(KeyError, match=r"sample 1 .*camera 'CAM_BACK' is missing.*present: "):
        ds[1]


# -- map and sweep files --------------------------------------------------------------------
@pytest.mark.parametrize('how', ['missing', 'corrupt'])
def test_map_file_missing_or_corrupt(root, how):
    for path in (root / 'maps' / 'expansion').glob('*.json'):
        if how == 'missing':
            path.unlink()
        else:
            path.write_text('{"version": "1.3", "polygon": [')
    ds = _dataset(root, MAP_CFG)
    location = ds.get_data_info(0)['map_location']
    expected = str(root / 'maps' / 'expansion' / f'{location}.json')
    with pytest.raises(FileNotFoundError if how == 'missing' else ValueError) as info:
        ds[0]
    msg = str(info.value)
    assert 'sample 0' in msg and expected in msg and 'nuScenes-map-expansion-v1.3.zip' in msg
    if how == 'corrupt':
        assert 'cannot be read (JSONDecodeError' in msg


def test_missing_sweep_file_is_named(tmp_path):
    """The camera configs read no sweep; mmdet3d's sweep loader (BEVFusion's pipeline) names
    the missing file."""
    from mmdet3d.datasets.transforms import LoadPointsFromMultiSweeps
    from mmdet3d.structures import LiDARPoints

    missing = tmp_path / 'sweeps' / 'LIDAR_TOP' / 'gone.pcd.bin'
    results = dict(points=LiDARPoints(np.zeros((4, 5), np.float32), points_dim=5),
                   timestamp=1.0,
                   lidar_sweeps=[dict(lidar_points=dict(lidar_path=str(missing),
                                                        lidar2sensor=np.eye(4)),
                                      timestamp=0.5, sample_data_token='x')])
    with pytest.raises(FileNotFoundError, match=str(missing)):
        LoadPointsFromMultiSweeps(sweeps_num=1, test_mode=True)(results)


# -- info files -----------------------------------------------------------------------------
def test_infos_without_gaussianlss_keys_stop_at_construction(root):
    """mmdet3d's own converter writes no visibility/category_name/map_location/scene_token."""
    data = _infos(root)
    for info in data['data_list']:
        info.pop('map_location')
        info.pop('scene_token')
        for inst in info['instances']:
            inst.pop('visibility')
    _write_infos(root, data)
    with pytest.raises(KeyError) as info:
        _dataset(root)
    msg = str(info.value)
    assert f'{root}/{TRAIN}' in msg
    assert "map_location, scene_token, instances[*]['visibility']" in msg
    assert "'category_name'" not in msg.split('lacks')[1].split('(sample')[0]
    assert (f'python tools/dataset_converters/create_data.py nuscenes --root-path {root}/ '
            '--version v1.0-mini --extra-tag nuscenes') in msg
    assert 'require_gaussianlss_keys=False' in msg
    # the opt-out builds (the annotation loader then needs require_bev_meta=False)
    assert len(_dataset(root, require_gaussianlss_keys=False)) == 3


@pytest.mark.parametrize('content', ['legacy', 'missing'])
def test_unloadable_info_file_names_the_command(root, content):
    if content == 'legacy':  # mmdet3d < 1.0's info format
        _write_infos(root, dict(infos=[dict(token='t')], metadata=dict(version='v1.0-mini')))
        error = ValueError
    else:
        (root / TRAIN).unlink()
        error = FileNotFoundError
    with pytest.raises(error) as info:
        _dataset(root)
    msg = str(info.value)
    assert f'info file {root}/{TRAIN} cannot be loaded as mmdet3d v2 nuScenes infos' in msg
    assert f'python tools/dataset_converters/create_data.py nuscenes --root-path {root}/' in msg


def test_infos_of_another_version_than_the_data_root(root):
    data = _infos(root)
    data['metainfo']['version'] = 'v1.0-trainval'  # the data root holds v1.0-mini only
    _write_infos(root, data)
    with pytest.raises(ValueError, match=r"made from nuScenes v1\.0-trainval, but the data root "
                       r".* holds \['v1\.0-mini'\] and no v1\.0-trainval/.*--version v1\.0-mini"):
        _dataset(root)


def test_trainval_infos_under_a_mini_config(root):
    """The *_nus-mini configs set metainfo version v1.0-mini; infos made from v1.0-trainval
    (both version folders extracted into one root) stop the run."""
    (root / 'v1.0-trainval').mkdir()
    data = _infos(root)
    data['metainfo']['version'] = 'v1.0-trainval'
    _write_infos(root, data)
    with pytest.raises(ValueError, match=r'made from nuScenes v1\.0-trainval but the config '
                       r"expects v1\.0-mini .*--version v1\.0-mini"):
        _dataset(root, MINI_CFG)
    # the file's version is kept when the config names none
    assert _dataset(root).metainfo['version'] == 'v1.0-trainval'


def test_mini_config_version_reaches_the_metric(root):
    ds = _dataset(root, MINI_CFG)
    assert ds.metainfo['version'] == 'v1.0-mini'


# -- samples without boxes ------------------------------------------------------------------
@pytest.mark.parametrize('cfg_path', [SEG_CFG, DET_CFG], ids=['segmentation', 'detection'])
def test_sample_without_boxes_is_a_valid_sample(root, cfg_path):
    data = _infos(root)
    data['data_list'][0]['instances'] = []
    data['data_list'][0]['cam_instances'] = {}
    _write_infos(root, data)
    item = _dataset(root, cfg_path)[0]
    sample = item['data_samples']
    if cfg_path == SEG_CFG:
        assert float(sample.gt_bev.seg.sum()) == 0
    else:
        assert len(sample.gt_instances_3d.labels_3d) == 0


# -- skip_bad_samples -----------------------------------------------------------------------
def test_skip_bad_samples_draws_another_and_carries_the_record(root):
    path = _image(root, 0)
    _corrupt(path, 'garbage')
    ds = _dataset(root, skip_bad_samples=True)
    item = ds[0]
    meta = item['data_samples'].metainfo
    assert meta['sample_idx'] != 0
    # one record per failed try (the random redraw may hit sample 0 again)
    records = meta['skipped_samples']
    assert records
    for record in records:
        assert record['index'] == 0 and record['token'] == ds.get_data_info(0)['token']
        assert record['error'].startswith('OSError:') and str(path) in record['error']
    # delivered once: the next sample carries no record
    assert 'skipped_samples' not in ds[1]['data_samples'].metainfo


def test_skip_bad_samples_gives_up_on_a_broken_dataset(root):
    for i in range(3):
        _corrupt(_image(root, i), 'missing')
    ds = _dataset(root, skip_bad_samples=True, max_refetch=4)
    with pytest.raises(RuntimeError, match=r'5 samples in a row could not be read '
                       r'\(max_refetch=4\).*FileNotFoundError'):
        ds[0]


def test_skip_bad_samples_is_for_training_only(root):
    with pytest.raises(ValueError, match='skip_bad_samples applies to training datasets only'):
        _dataset(root, split='val', skip_bad_samples=True)


def test_skip_bad_samples_leaves_bugs_alone(root):
    """Only read errors are skipped: a TypeError of a transform still stops."""
    ds = _dataset(root, skip_bad_samples=True)

    def broken(results):
        raise TypeError('a bug')

    ds.pipeline.transforms.insert(0, broken)
    with pytest.raises(TypeError, match='a bug'):
        ds[0]
