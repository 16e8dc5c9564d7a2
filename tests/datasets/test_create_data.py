"""tools/dataset_converters/create_data.py: errors on bad input, and the synthetic tiny dataset
end to end."""
from __future__ import annotations

import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from glss_data_helpers import CAMS

from projects.GaussianLSS.gaussianlss.geometry import project_points_np
from projects.GaussianLSS.gaussianlss.datasets.nuscenes_converter import (check_nuscenes_root,
                                                                          create_nuscenes_infos)

REPO = Path(__file__).resolve().parents[2]


def test_cli_wrong_version_folder(tmp_path):
    (tmp_path / 'v1.0-mini').mkdir()
    proc = subprocess.run([sys.executable,
                           str(REPO / 'tools' / 'dataset_converters' / 'create_data.py'),
                           'nuscenes', '--root-path', str(tmp_path), '--version', 'v1.0-trainval'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert str(tmp_path / 'v1.0-trainval') in proc.stderr
    assert "v1.0-mini" in proc.stderr and 'download' in proc.stderr


def test_root_and_table_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match='does not exist.*download'):
        check_nuscenes_root(tmp_path / 'absent', 'v1.0-mini')
    (tmp_path / 'v1.0-mini').mkdir()
    with pytest.raises(FileNotFoundError, match=r'v1\.0-mini/attribute\.json'):
        check_nuscenes_root(tmp_path, 'v1.0-mini')
    with pytest.raises(ValueError, match='version must be one of'):
        check_nuscenes_root(tmp_path, 'v2.0')


@pytest.fixture(scope='module')
def synthetic_root(tmp_path_factory) -> Path:
    try:
        from projects.GaussianLSS.nuscenes_synthetic import generate_synthetic_nuscenes
    except ImportError as err:  # the generator lives in a sibling package
        pytest.skip(f'synthetic nuScenes generator not importable: {err}')
    return Path(generate_synthetic_nuscenes(tmp_path_factory.mktemp('syn') / 'nuscenes',
                                            preset='tiny', seed=0))


@pytest.fixture(scope='module')
def infos(synthetic_root, tmp_path_factory) -> dict:
    from tools.dataset_converters import create_data
    out = tmp_path_factory.mktemp('infos')
    written = create_data.main(['nuscenes', '--root-path', str(synthetic_root), '--version',
                                'v1.0-mini', '--out-dir', str(out), '--max-sweeps', '2'])
    assert set(written) == {'train', 'val'}
    return {k: pickle.loads(Path(v).read_bytes()) for k, v in written.items()}


def test_infos_have_mmdet3d_format(infos, real_sample):
    """Same keys and value types as the real mmdet3d info, plus our extra keys."""
    _, real = real_sample
    ref = real['data_list'][0]
    for split, data in infos.items():
        assert data['metainfo']['dataset'] == 'nuscenes'
        assert data['metainfo']['version'] == 'v1.0-mini'
        assert data['metainfo']['info_version'] == '1.1'
        assert list(data['metainfo']['categories'])[:10] == list(real['metainfo']['categories'])
        assert [i['sample_idx'] for i in data['data_list']] == list(range(len(data['data_list'])))
        for info in data['data_list']:
            extra = {'map_location', 'scene_token', 'lidar_sweeps'}
            assert set(info) - extra == set(ref)
            assert set(info['images']) == set(ref['images'])
            for cam in CAMS:
                assert set(info['images'][cam]) == set(ref['images'][cam])
                assert np.asarray(info['images'][cam]['cam2img']).shape == (3, 3)
                assert np.asarray(info['images'][cam]['lidar2cam']).shape == (4, 4)
            assert set(info['lidar_points']) == set(ref['lidar_points'])
            assert np.asarray(info['ego2global']).shape == (4, 4)
            assert set(info['cam_instances']) == set(ref['cam_instances'])
            for inst in info['instances']:
                assert set(inst) - {'visibility', 'category_name'} == set(ref['instances'][0])
                for key, val in ref['instances'][0].items():
                    assert isinstance(inst[key], type(val)), key
                assert len(inst['bbox_3d']) == 7 and 1 <= inst['visibility'] <= 4
            assert all(len(s['lidar_points']['lidar2sensor']) == 4
                       for s in info.get('lidar_sweeps', []))


def test_infos_follow_the_tables(infos, synthetic_root):
    """Splits are the devkit's mini splits; extra keys come from the annotation tables."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils import splits

    nusc = NuScenes('v1.0-mini', str(synthetic_root), verbose=False)
    for split, names in (('train', splits.mini_train), ('val', splits.mini_val)):
        for info in infos[split]['data_list']:
            sample = nusc.get('sample', info['token'])
            scene = nusc.get('scene', sample['scene_token'])
            assert scene['name'] in names
            assert info['map_location'] == nusc.get('log', scene['log_token'])['location']
            assert info['scene_token'] == scene['token']
            anns = [nusc.get('sample_annotation', t) for t in sample['anns']]
            categories = [a['category_name'] for a in anns]
            assert [i['category_name'] for i in info['instances']] == categories
            assert [i['visibility'] for i in info['instances']] == [int(a['visibility_token'])
                                                                    for a in anns]


def test_synthetic_calibration_chain(infos):
    """Box centres through cam2img @ lidar2cam land on mmdet3d's cam_instances centres."""
    n = 0
    for info in infos['train']['data_list']:
        centres = np.array([b['bbox_3d'][:3] for b in info['instances']])
        for cam in CAMS:
            c = info['images'][cam]
            k = np.eye(4)
            k[:3, :3] = c['cam2img']
            l2c = np.asarray(c['lidar2cam'])
            in_cam = centres @ l2c[:3, :3].T + l2c[:3, 3]
            for ci in info['cam_instances'][cam]:
                i = int(np.argmin(np.linalg.norm(in_cam - ci['bbox_3d'][:3], axis=1)))
                uv, _ = project_points_np(centres[i:i + 1], k @ l2c)
                np.testing.assert_allclose(uv[0], ci['center_2d'], atol=5e-3)
                n += 1
    assert n > 10


def test_pipeline_on_synthetic(infos, synthetic_root, tmp_path):
    from projects.GaussianLSS.gaussianlss.datasets import GaussianLSSNuScenesDataset

    ann = tmp_path / 'infos_train.pkl'
    ann.write_bytes(pickle.dumps(infos['train']))
    pipeline = [dict(type='LoadGaussianLSSMultiViewImages'),
                dict(type='LoadGaussianLSSAnnotations3D'),
                dict(type='GaussianLSSImageAug', final_size=(112, 240)),
                dict(type='GaussianLSSBEVAug', rot_range=(-0.3, 0.3), flip_x_prob=0.5),
                dict(type='GaussianLSSBEVTargets'),
                dict(type='GaussianLSSMapLayers', data_root=str(synthetic_root)),
                dict(type='PackGaussianLSSInputs')]
    ds = GaussianLSSNuScenesDataset(data_root=str(synthetic_root), ann_file=str(ann),
                                    pipeline=pipeline, keep_empty_boxes=True)
    assert len(ds) == len(infos['train']['data_list'])
    out = ds[0]
    assert out['inputs']['img'].shape == (6, 3, 112, 240)
    bev = out['data_samples'].gt_bev
    assert bev.seg.shape == (2, 200, 200) and bev.map.shape == (4, 200, 200)
    assert bev.seg[0].sum() > 0 and bev.map[0].sum() > 0  # vehicles and drivable area
    # every vehicle box centre inside the grid is a vehicle pixel
    boxes = out['data_samples'].gt_instances_3d.bboxes_3d
    names = ds.get_data_info(0)['ann_info']['category_name']
    for (x, y), name in zip(boxes.gravity_center[:, :2].tolist(), names):
        if name.startswith('vehicle.') and abs(x) < 50 and abs(y) < 50:
            assert bev.seg[0, int((y + 50) / 0.5), int((x + 50) / 0.5)] == 1
    # vehicles drive on the drivable area
    veh = bev.seg[0] > 0
    assert float((bev.map[0][veh] > 0).float().mean()) > 0.8


def test_missing_inputs_name_the_path(synthetic_root, tmp_path):
    root = tmp_path / 'copy'
    shutil.copytree(synthetic_root, root)
    img = next((root / 'samples' / 'CAM_FRONT').glob('*.jpg'))
    img.unlink()
    with pytest.raises(FileNotFoundError, match=rf'CAM_FRONT file .*{img.name}.*download'):
        create_nuscenes_infos(root, 'v1.0-mini', out_dir=tmp_path / 'o', verbose=False)
    shutil.rmtree(root / 'samples')
    shutil.copytree(synthetic_root / 'samples', root / 'samples')
    map_file = next((root / 'maps' / 'expansion').glob('*.json'))
    map_file.unlink()
    with pytest.raises(FileNotFoundError, match=rf'{map_file.name}.*map expansion'):
        create_nuscenes_infos(root, 'v1.0-mini', out_dir=tmp_path / 'o', verbose=False)
