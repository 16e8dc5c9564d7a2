"""Tests of the synthetic nuScenes generator (tiny preset) against the official devkit.

The dataset is generated once per module through the CLI's ``main`` (tools/
create_synthetic_nuscenes.py) with the per-pixel debug buffers, which record which object the
renderer drew at each pixel and its ray distance.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('cv2')
pytest.importorskip('shapely')
pytest.importorskip('pyquaternion')

import projects.GaussianLSS.nuscenes_synthetic as SYN  # noqa: E402
from tools.dataset_converters import create_synthetic_nuscenes as CLI  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
CAMERAS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
           'CAM_BACK_RIGHT')


@pytest.fixture(scope='module')
def tiny_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp('synthetic') / 'nus'
    rc = CLI.main(['--out-dir', str(root), '--preset', 'tiny', '--seed', '0', '--write-debug'])
    assert rc == 0
    return root


@pytest.fixture(scope='module')
def nusc(tiny_root):
    nuscenes = pytest.importorskip('nuscenes.nuscenes')
    return nuscenes.NuScenes(version='v1.0-mini', dataroot=str(tiny_root), verbose=False)


def _file_digests(root: Path, skip_debug: bool = False) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob('*')) if p.is_file()
            and not (skip_debug and p.relative_to(root).parts[0] == 'debug')}


# ---------------------------------------------------------------------------------------------
def test_tables_load_in_devkit(tiny_root, nusc):
    from nuscenes.utils import splits

    tables = sorted(p.stem for p in (tiny_root / 'v1.0-mini').glob('*.json'))
    assert tables == sorted(SYN.generator.Tables(0).t)
    assert len(tables) == 13
    names = {s['name'] for s in nusc.scene}
    assert names == {'scene-0061', 'scene-0103'}
    assert names & set(splits.mini_train) and names & set(splits.mini_val)
    assert [v['token'] for v in nusc.visibility] == ['1', '2', '3', '4']
    assert [v['level'] for v in nusc.visibility] == ['v0-40', 'v40-60', 'v60-80', 'v80-100']
    assert {c['name'] for c in nusc.category} >= {'vehicle.car', 'human.pedestrian.adult',
                                                  'movable_object.barrier'}
    locations = {nusc.get('log', s['log_token'])['location'] for s in nusc.scene}
    assert locations == {'singapore-onenorth', 'boston-seaport'}
    for scene in nusc.scene:
        token, stamps = scene['first_sample_token'], []
        while token:
            sample = nusc.get('sample', token)
            stamps.append(sample['timestamp'])
            assert set(sample['data']) == set(CAMERAS) | {'LIDAR_TOP'}
            for channel, sd_token in sample['data'].items():
                sd = nusc.get('sample_data', sd_token)
                assert sd['is_key_frame']
                assert sd['filename'].startswith(f'samples/{channel}/')
                assert f'__{channel}__{sd["timestamp"]}.' in sd['filename']
                assert (tiny_root / sd['filename']).is_file()
                if sd['prev']:
                    assert nusc.get('sample_data', sd['prev'])['next'] == sd_token
            token = sample['next']
        assert len(stamps) == scene['nbr_samples'] == 3
        assert np.all(np.diff(stamps) == 500_000)  # 2 Hz keyframes, microseconds


def test_images_match_calibration(tiny_root, nusc):
    import cv2

    sd = nusc.get('sample_data', nusc.sample[0]['data']['CAM_FRONT'])
    image = cv2.imread(str(tiny_root / sd['filename']))
    assert image.shape == (sd['height'], sd['width'], 3) == (225, 400, 3)
    cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    k = np.array(cs['camera_intrinsic'])
    # The 1600x900 intrinsics scaled by 1/4.
    np.testing.assert_allclose(k[0, 0], 1266.41720305 / 4, rtol=1e-6)
    np.testing.assert_allclose(k[:2, 2], [816.26701974 / 4, 491.50706579 / 4], rtol=1e-6)


def test_rig_equals_real_nuscenes_calibration(real_info):
    info = real_info
    rig = SYN.rig.build_rig((1600, 900))
    for channel in CAMERAS:
        real = info['images'][channel]
        np.testing.assert_allclose(rig[channel].intrinsic, np.array(real['cam2img']), atol=1e-5)
        np.testing.assert_allclose(rig[channel].sensor2ego, np.array(real['cam2ego']),
                                   atol=2e-6)
    np.testing.assert_allclose(rig['LIDAR_TOP'].sensor2ego,
                               np.array(info['lidar_points']['lidar2ego']), atol=2e-6)


def test_map_expansion_works_with_map_api(tiny_root, nusc):
    map_api = pytest.importorskip('nuscenes.map_expansion.map_api')
    layers = ['drivable_area', 'ped_crossing', 'walkway', 'road_divider', 'lane_divider']
    seen = {name: 0 for name in layers}
    for scene in nusc.scene:
        location = nusc.get('log', scene['log_token'])['location']
        nmap = map_api.NuScenesMap(dataroot=str(tiny_root), map_name=location)
        sample = nusc.get('sample', scene['first_sample_token'])
        pose = nusc.get('ego_pose', nusc.get('sample_data',
                                             sample['data']['LIDAR_TOP'])['ego_pose_token'])
        x, y = pose['translation'][:2]
        records = nmap.get_records_in_patch((x - 60, y - 60, x + 60, y + 60),
                                            layers + ['road_segment', 'lane'])
        for name in layers:
            seen[name] += len(records[name])
        assert records['drivable_area'] and records['road_segment'] and records['lane']
        # The ego stands on the drivable area and on a lane.
        assert nmap.layers_on_point(x, y, ['drivable_area'])['drivable_area']
        assert nmap.get_closest_lane(x, y, radius=3.0)
        walk = nmap.get('walkway', records['walkway'][0])
        assert nmap.extract_polygon(walk['polygon_token']).area > 10.0
        mask = nmap.get_map_mask((x, y, 100, 100), 0.0, layers, (200, 200))
        assert mask.shape == (5, 200, 200)
        assert 0.05 < mask[0].mean() < 0.9    # drivable area around the ego
        assert mask[2].any() and mask[3].any()
        # The semantic prior png of the map table.
        map_rec = next(m for m in nusc.map if scene['log_token'] in m['log_tokens'])
        assert (tiny_root / map_rec['filename']).is_file()
    assert all(count > 0 for count in seen.values()), seen


def test_projected_centres_land_on_their_object(tiny_root, nusc):
    from nuscenes.utils.geometry_utils import view_points

    own = occluded = 0
    for sample in nusc.sample:
        for channel in CAMERAS:
            sd_token = sample['data'][channel]
            debug = np.load(tiny_root / 'debug' / f'{sd_token}.npz')
            ids, depth, tokens = debug['ids'], debug['depth'].astype(np.float32), debug['tokens']
            _, boxes, k = nusc.get_sample_data(sd_token)
            h, w = ids.shape
            for box in boxes:
                centre = box.center
                if centre[2] < 1.0:
                    continue
                u, v = view_points(centre[:, None], k, normalize=True)[:2, 0]
                if not (0 <= u < w and 0 <= v < h):
                    continue
                pid = int(ids[int(v), int(u)])
                if pid and tokens[pid - 1] == box.token:
                    own += 1
                else:
                    # Another object is drawn there: it must be nearer than the box centre.
                    assert pid != 0, f'{box.name} {box.token}: ground/sky at its centre'
                    assert depth[int(v), int(u)] < np.linalg.norm(centre), box.token
                    occluded += 1
    assert own >= 30, (own, occluded)
    assert own > 2 * occluded


def test_lidar_counts_match_devkit(tiny_root, nusc):
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import points_in_box

    total = 0
    for sample in nusc.sample:
        sd_token = sample['data']['LIDAR_TOP']
        path, boxes, _ = nusc.get_sample_data(sd_token)
        raw = np.fromfile(path, dtype=np.float32)
        assert raw.size % 5 == 0
        pts = raw.reshape(-1, 5)
        assert len(pts) > 5000
        assert set(np.unique(pts[:, 4]).astype(int)) <= set(range(32))
        assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 255))
        cloud = LidarPointCloud.from_file(path)
        for box in boxes:
            ann = nusc.get('sample_annotation', box.token)
            assert ann['num_radar_pts'] == 0
            assert ann['num_lidar_pts'] == int(points_in_box(box, cloud.points[:3]).sum())
            total += ann['num_lidar_pts']
    assert total > 1000


def test_tracks_velocities_and_attributes(nusc):
    attr_name = {a['token']: a['name'] for a in nusc.attribute}
    moving_checked = 0
    for inst in nusc.instance:
        anns = []
        token = inst['first_annotation_token']
        while token:
            anns.append(nusc.get('sample_annotation', token))
            token = anns[-1]['next']
        assert len(anns) == inst['nbr_annotations']
        assert anns[-1]['token'] == inst['last_annotation_token']
        category = nusc.get('category', inst['category_token'])['name']
        for ann in anns:
            names = [attr_name[t] for t in ann['attribute_tokens']]
            if category.startswith('movable_object'):
                assert names == []
                continue
            assert len(names) == 1, (category, names)
            if ann['prev'] and ann['next']:
                speed = float(np.linalg.norm(nusc.box_velocity(ann['token'])[:2]))
                if category.startswith('human.pedestrian'):
                    assert names[0] == ('pedestrian.moving' if speed > 0.3
                                        else 'pedestrian.standing'), (speed, names)
                elif category.startswith('vehicle') and category not in (
                        'vehicle.bicycle', 'vehicle.motorcycle'):
                    if speed > 1.0:
                        assert names[0] == 'vehicle.moving', (speed, names)
                        moving_checked += 1
                    elif speed < 0.05:
                        assert names[0] in ('vehicle.parked', 'vehicle.stopped'), names
    assert moving_checked > 0


def test_visibility_tokens_follow_occlusion(tiny_root, nusc):
    from nuscenes.utils.geometry_utils import view_points

    tokens = [a['visibility_token'] for a in nusc.sample_annotation]
    assert set(tokens) <= {'1', '2', '3', '4'}
    assert '4' in tokens and len(set(tokens)) >= 2
    centre_hidden, centre_free = [], []
    for sample in nusc.sample:
        for channel in CAMERAS:
            sd_token = sample['data'][channel]
            debug = np.load(tiny_root / 'debug' / f'{sd_token}.npz')
            ids, names = debug['ids'], debug['tokens']
            _, boxes, k = nusc.get_sample_data(sd_token)
            for box in boxes:
                if box.center[2] < 1.0:
                    continue
                u, v = view_points(box.center[:, None], k, normalize=True)[:2, 0]
                if not (0 <= u < ids.shape[1] and 0 <= v < ids.shape[0]):
                    continue
                pid = int(ids[int(v), int(u)])
                vis = int(nusc.get('sample_annotation', box.token)['visibility_token'])
                (centre_free if pid and names[pid - 1] == box.token else centre_hidden).append(vis)
    assert centre_hidden and centre_free
    assert np.mean(centre_hidden) < np.mean(centre_free)


def test_fast_renderer_matches_slab_reference():
    rng = np.random.default_rng(3)
    net = SYN.roadmap.make_network('boston-seaport', rng, 3, (55.0, 70.0))
    materials = SYN.roadmap.rasterize_materials(net, rng)
    tex = SYN.render.GroundTexture(SYN.roadmap.texture_from_materials(materials, rng),
                                   materials, SYN.roadmap.MAP_RES)
    scene = SYN.traffic.simulate_scene(net, np.random.default_rng(4), 2)
    objs, _ = SYN.generator._frame_objects(scene, 1)
    rig = SYN.rig.build_rig((320, 180))
    for channel in ('CAM_FRONT', 'CAM_BACK_LEFT'):
        cam = SYN.render.CameraModel(rig[channel])
        _, ids, depth, own = SYN.render.render_camera(cam, scene.ego[1], tex, objs)
        _, ids_ref, depth_ref, own_ref = SYN.render.render_camera_reference(
            cam, scene.ego[1], tex, objs)
        assert (ids > 0).mean() > 0.01
        assert (ids == ids_ref).mean() > 0.985
        both = (ids == ids_ref) & (ids > 0)
        rel = np.abs(depth[both] - depth_ref[both]) / depth_ref[both]
        # Equal up to pixels on polygon edges (there the face planes meet at a grazing angle).
        assert (rel > 1e-3).mean() < 0.03 and rel.max() < 0.1
        assert abs(int(own.sum()) - int(own_ref.sum())) <= 0.05 * own_ref.sum() + 20


def test_deterministic_for_a_seed(tiny_root, tmp_path):
    again = SYN.generate_synthetic_nuscenes(tmp_path / 'again', preset='tiny', seed=0, workers=1)
    assert _file_digests(again) == _file_digests(tiny_root, skip_debug=True)
    other = SYN.generate_synthetic_nuscenes(tmp_path / 'other', preset='tiny', seed=1,
                                            samples_per_scene=1, image_size=(64, 36))
    ann = json.loads((other / 'v1.0-mini' / 'sample_annotation.json').read_text())
    ref = json.loads((tiny_root / 'v1.0-mini' / 'sample_annotation.json').read_text())
    assert ann[0]['translation'] != ref[0]['translation']


def test_bad_options_raise(tmp_path, tiny_root):
    gen = SYN.generate_synthetic_nuscenes
    with pytest.raises(ValueError, match='preset'):
        gen(tmp_path / 'a', preset='huge')
    with pytest.raises(ValueError, match='num_scenes'):
        gen(tmp_path / 'a', num_scenes=1)
    with pytest.raises(ValueError, match='image_size'):
        gen(tmp_path / 'a', image_size=(8, 8))
    with pytest.raises(ValueError, match='unknown option'):
        gen(tmp_path / 'a', num_keyframes=3)
    with pytest.raises(ValueError, match='mini_val'):
        gen(tmp_path / 'a', scene_names=['scene-0061', 'scene-0553'])
    with pytest.raises(ValueError, match='seed'):
        gen(tmp_path / 'a', seed=-1)
    with pytest.raises(FileExistsError, match='overwrite'):
        gen(tiny_root)
    assert CLI.main(['--out-dir', str(tmp_path / 'b'), '--num-scenes', '11']) == 2
    assert not (tmp_path / 'b' / 'v1.0-mini').exists()


@pytest.mark.parametrize('statement', [
    'import projects.GaussianLSS.nuscenes_synthetic as s; s.generate_synthetic_nuscenes',
    'import runpy; runpy.run_path("tools/dataset_converters/create_synthetic_nuscenes.py", '
    'run_name="not_main")',
])
def test_generator_imports_no_model_framework(statement):
    """The generator package and its CLI load without torch, mmcv, mmengine or mmdet3d (and
    without the plugin package), in a fresh interpreter."""
    heavy = ('torch', 'mmcv', 'mmengine', 'mmdet', 'mmdet3d', 'projects.GaussianLSS.gaussianlss')
    code = (f'import sys; {statement}; '
            f'print(",".join(m for m in {heavy!r} if m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                         text=True, env={**os.environ, 'PYTHONPATH': str(REPO_ROOT)},
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '', f'imported {out.stdout.strip()}'


def test_package_all_names_exist():
    assert sorted(SYN.__all__) == sorted(set(SYN.__all__))
    for name in SYN.__all__:
        assert hasattr(SYN, name), name
