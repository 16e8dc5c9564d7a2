"""Pipeline transforms on data the tests make: camera geometry, BEV augmentation, targets, maps."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from glss_data_helpers import blob_centroid, blob_image, front_camera, write_map
from matplotlib.path import Path as MplPath
from mmdet3d.registry import TRANSFORMS
from mmengine.config import Config
from mmdet3d.structures import LiDARInstance3DBoxes

from projects.GaussianLSS.gaussianlss.datasets.transforms.bev_targets import \
    rasterize_bev_targets
from projects.GaussianLSS.gaussianlss.geometry import (BEVGrid, bev_aug_matrix, box_bev_corners,
                                                       project_points_np)


def build(cfg: dict):
    return TRANSFORMS.build(cfg)


REPO = Path(__file__).resolve().parents[2]
BASE_DATA = 'configs/_base_/datasets/nuscenes_bev_vehicle.py'
CFG_448 = 'configs/gaussianlss/gaussianlss_effb4_448x800_vehicle.py'


# ----------------------------------------------------------------------------- loading
def _write_views(tmp_path, n=2, size=(450, 800)):
    k, e = front_camera(size[1], size[0])
    images = {}
    for i in range(n):
        path = tmp_path / f'cam{i}.jpg'
        img = np.full((*size, 3), 40 * (i + 1), np.uint8)
        assert cv2.imwrite(str(path), img)
        images[f'CAM_{i}'] = dict(img_path=str(path), cam2img=k.tolist(), lidar2cam=e.tolist())
    return images, k, e


def test_load_images_and_matrices(tmp_path):
    images, k, e = _write_views(tmp_path, n=3)
    res = build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images, token='t'))
    assert len(res['img']) == 3 and res['img'][0].shape == (450, 800, 3)
    assert res['img'][0].dtype == np.uint8 and int(res['img'][2][0, 0, 0]) == 120
    k4 = np.eye(4)
    k4[:3, :3] = k
    for key, shape in (('cam2img', (3, 4, 4)), ('lidar2cam', (3, 4, 4)),
                       ('lidar2img', (3, 4, 4)), ('img_aug_matrix', (3, 4, 4)),
                       ('lidar_aug_matrix', (4, 4))):
        assert res[key].shape == shape, key
    np.testing.assert_allclose(res['lidar2img'][1], k4 @ e)
    np.testing.assert_allclose(res['img_aug_matrix'], np.tile(np.eye(4), (3, 1, 1)))
    np.testing.assert_allclose(res['cam2lidar'][0] @ e, np.eye(4), atol=1e-12)
    assert res['cam_names'] == ['CAM_0', 'CAM_1', 'CAM_2'] and res['num_views'] == 3
    ordered = build(dict(type='LoadGaussianLSSMultiViewImages',
                         camera_order=['CAM_2', 'CAM_0']))(dict(images=images))
    assert ordered['cam_names'] == ['CAM_2', 'CAM_0'] and int(ordered['img'][0][0, 0, 0]) == 120


def test_load_missing_image_names_file(tmp_path):
    images, _, _ = _write_views(tmp_path)
    images['CAM_1']['img_path'] = str(tmp_path / 'nope.jpg')
    with pytest.raises(FileNotFoundError, match=r"CAM_1.*nope\.jpg"):
        build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images))


def test_load_corrupt_image_names_file(tmp_path):
    images, _, _ = _write_views(tmp_path)
    (tmp_path / 'cam0.jpg').write_bytes(b'this is not a jpeg at all')
    with pytest.raises(OSError, match=r"CAM_0.*cannot be decoded.*cam0\.jpg"):
        build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images))
    data = (tmp_path / 'cam1.jpg').read_bytes()
    (tmp_path / 'cam1.jpg').write_bytes(data[:len(data) // 2])  # truncated JPEG
    images['CAM_0'] = images['CAM_1']
    with pytest.raises(OSError, match=r"truncated.*cam1\.jpg"):
        build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images))


@pytest.mark.parametrize('key', ['cam2img', 'lidar2cam', 'img_path'])
def test_load_missing_calibration_names_key(tmp_path, key):
    images, _, _ = _write_views(tmp_path)
    del images['CAM_1'][key]
    with pytest.raises(KeyError, match=rf"{key}.*CAM_1.*sample tok"):
        build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images, token='tok'))
    images, _, _ = _write_views(tmp_path)
    images['CAM_0']['cam2img'] = [[1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match=r"cam2img.*CAM_0.*3x3"):
        build(dict(type='LoadGaussianLSSMultiViewImages'))(dict(images=images))
    with pytest.raises(KeyError, match=r"CAM_9.*missing"):
        build(dict(type='LoadGaussianLSSMultiViewImages', camera_order=['CAM_9']))(
            dict(images=images))


# ------------------------------------------------------------------- image augmentation
POINT = np.array([[2.3, 14.0, 0.4]])  # LiDAR metres, in front of front_camera()

AUGS = {
    'resize': dict(final_size=(225, 400), resize_lim=(0.5, 0.5)),
    'resize_fit_width': dict(final_size=(224, 480)),
    'crop': dict(final_size=(300, 500), resize_lim=(1.0, 1.0), bot_pct_lim=(0.1, 0.1)),
    'flip': dict(final_size=(450, 800), resize_lim=(1.0, 1.0), rand_flip=True, flip_prob=1.0),
    'rotate': dict(final_size=(450, 800), resize_lim=(1.0, 1.0), rot_lim=(12.0, 12.0)),
    'all': dict(final_size=(256, 704), resize_lim=(0.9, 0.9), bot_pct_lim=(0.05, 0.05),
                rot_lim=(-7.0, -7.0), rand_flip=True, flip_prob=1.0),
    'bevdet_random': dict(final_size=(256, 704), resize_lim=(0.38, 0.55), rot_lim=(-5.4, 5.4),
                          rand_flip=True),
    'nearest': dict(final_size=(256, 704), resize_lim=(0.9, 0.9), rot_lim=(6.0, 6.0),
                    interpolation='nearest'),
    'stretch': dict(final_size=(224, 480), fit='stretch', resize_lim=(0.6, 0.6),
                    top_pct_lim=(0.17, 0.17)),
    'stretch_authors': dict(final_size=(224, 480), fit='stretch', resize_lim=(0.294, 0.308),
                            top_pct_lim=(0.17, 0.17), zoom_lim=(0.95, 1.05),
                            rot_lim=(-2.5, 2.5), interpolation='nearest'),
    'stretch_zoom_flip_rotate': dict(final_size=(300, 500), fit='stretch', resize_lim=(0.9, 0.9),
                                     top_pct_lim=(0.1, 0.1), zoom_lim=(0.8, 0.8),
                                     rot_lim=(4.0, 4.0), rand_flip=True, flip_prob=1.0),
    'stretch_zoom_in': dict(final_size=(224, 480), fit='stretch', resize_lim=(0.6, 0.6),
                            zoom_lim=(1.3, 1.3), interpolation='bilinear'),
    # the authors' detector (SparseBEV's RandomTransformImage): one draw for all views
    'authors_detector_shared': dict(final_size=(256, 704), resize_lim=(0.38, 0.55),
                                    rand_flip=True, shared_across_views=True),
}


@pytest.mark.parametrize('name', list(AUGS))
def test_image_aug_keeps_projection(name):
    """The augmented matrix projects a 3D point onto the warped blob drawn at its pixel."""
    np.random.seed(3)
    k, e = front_camera()
    k4 = np.eye(4)
    k4[:3, :3] = k
    l2i = k4 @ e
    uv0, depth = project_points_np(POINT, l2i)
    assert depth[0] > 0
    img = blob_image(450, 800, tuple(uv0[0]), sigma=5.0)
    res = dict(img=[img, img.copy()], img_aug_matrix=np.tile(np.eye(4), (2, 1, 1)))
    aug = build(dict(type='GaussianLSSImageAug', **AUGS[name]))
    res = aug(res)
    assert res['img'][0].shape[:2] == tuple(AUGS[name]['final_size'])
    for v in range(2):
        uv, _ = project_points_np(POINT, l2i, res['img_aug_matrix'][v])
        got = blob_centroid(res['img'][v])
        assert np.hypot(got[0] - uv[0, 0], got[1] - uv[0, 1]) < 0.25, (name, got, uv)
    if name == 'flip':
        assert all(p['flip'] for p in res['img_aug_params'])


def test_image_aug_shared_across_views_draws_once_per_sample():
    """``shared_across_views``: every view gets the same parameters and the same affine
    (composed onto its own previous matrix), the projection stays exact in every view, and
    the draws still vary from sample to sample; without it the views differ."""
    k, e = front_camera()
    k4 = np.eye(4)
    k4[:3, :3] = k
    l2i = k4 @ e
    uv0, _ = project_points_np(POINT, l2i)
    # (front_camera() is an 800x450 camera: the scales keep the point inside the crop)
    cfg = dict(type='GaussianLSSImageAug', final_size=(256, 704), resize_lim=(0.88, 1.0),
               rand_flip=True)
    n = 6
    # distinct previous matrices (a prior resize of each view by its own factor)
    old = np.stack([np.diag([1.0 + 0.01 * v, 1.0 + 0.01 * v, 1.0, 1.0]) for v in range(n)])
    img = blob_image(450, 800, tuple(uv0[0]), sigma=5.0)

    def run(shared: bool, seed: int):
        np.random.seed(seed)
        res = dict(img=[img.copy() for _ in range(n)], img_aug_matrix=old.copy())
        return build(dict(cfg, shared_across_views=shared))(res)

    flips = set()
    scales = set()
    for seed in range(6):
        res = run(True, seed)
        params = res['img_aug_params']
        assert all(p == params[0] for p in params[1:]), params
        flips.add(params[0]['flip'])
        scales.add(params[0]['scale'])
        new = res['img_aug_matrix'] @ np.linalg.inv(old)  # the affine of this draw
        np.testing.assert_allclose(new, np.broadcast_to(new[0], new.shape), atol=1e-12)
        for v in range(n):
            np.testing.assert_array_equal(res['img'][v], res['img'][0])
        # exact projection through the composed matrix (the pixels do not see `old`)
        uv, _ = project_points_np(POINT, l2i, new[0])
        got = blob_centroid(res['img'][0])
        assert np.hypot(got[0] - uv[0, 0], got[1] - uv[0, 1]) < 0.25, (got, uv)
    assert flips == {True, False} and len(scales) > 1  # still random from sample to sample
    params = run(False, 0)['img_aug_params']
    assert len({p['scale'] for p in params}) > 1  # the default: one draw per view
    with pytest.raises(ValueError, match='first view'):
        build(dict(cfg, shared_across_views=True))(dict(
            img=[img, img[:400]], img_aug_matrix=np.tile(np.eye(4), (2, 1, 1))))


def test_image_aug_composes_with_previous_matrix():
    np.random.seed(0)
    k, e = front_camera()
    k4 = np.eye(4)
    k4[:3, :3] = k
    l2i = k4 @ e
    uv0, _ = project_points_np(POINT, l2i)
    res = dict(img=[blob_image(450, 800, tuple(uv0[0]), sigma=5.0)],
               img_aug_matrix=np.eye(4)[None])
    res = build(dict(type='GaussianLSSImageAug', final_size=(400, 700), resize_lim=(0.95, 0.95),
                     rot_lim=(5.0, 5.0)))(res)
    res = build(dict(type='GaussianLSSImageAug', final_size=(300, 600), resize_lim=(0.8, 0.8),
                     rand_flip=True, flip_prob=1.0))(res)
    uv, _ = project_points_np(POINT, l2i, res['img_aug_matrix'][0])
    got = blob_centroid(res['img'][0])
    assert np.hypot(got[0] - uv[0, 0], got[1] - uv[0, 1]) < 0.3


@pytest.mark.parametrize('size,scale,top', [((224, 480), 0.3, 46), ((448, 800), 0.5, 2)])
def test_image_aug_paper_settings(size, scale, top):
    """1600x900 -> fit the width, crop from the top (GaussianLSS/CVT)."""
    img = np.zeros((900, 1600, 3), np.uint8)
    img[-4:] = 255  # the bottom rows must survive the crop
    aug = build(dict(type='GaussianLSSImageAug', final_size=size, test_mode=True))
    res = aug(dict(img=[img], img_aug_matrix=np.eye(4)[None]))
    expected = np.eye(4)
    expected[0, 0] = expected[1, 1] = scale
    expected[1, 3] = -top
    np.testing.assert_allclose(res['img_aug_matrix'][0], expected, atol=1e-12)
    assert res['img'][0].shape == (*size, 3) and res['img'][0][-1].mean() > 200


def test_image_aug_test_mode_is_deterministic():
    img = (np.random.RandomState(0).rand(900, 1600, 3) * 255).astype(np.uint8)
    cfg = dict(type='GaussianLSSImageAug', final_size=(256, 704), resize_lim=(0.38, 0.55),
               rot_lim=(-5.4, 5.4), rand_flip=True, test_mode=True)
    a = build(cfg)(dict(img=[img], img_aug_matrix=np.eye(4)[None]))
    b = build(cfg)(dict(img=[img], img_aug_matrix=np.eye(4)[None]))
    np.testing.assert_array_equal(a['img'][0], b['img'][0])
    np.testing.assert_array_equal(a['img_aug_matrix'], b['img_aug_matrix'])
    p = a['img_aug_params'][0]
    assert not p['flip'] and p['rotate'] == 0.0 and p['scale'][0] == pytest.approx(0.465)


def test_image_aug_bad_arguments():
    with pytest.raises(ValueError, match='final_size'):
        build(dict(type='GaussianLSSImageAug', final_size=(0, 10)))
    with pytest.raises(ValueError, match='resize_lim'):
        build(dict(type='GaussianLSSImageAug', resize_lim=(0.5, 0.4)))
    with pytest.raises(KeyError, match='LoadGaussianLSSMultiViewImages'):
        build(dict(type='GaussianLSSImageAug'))(dict())
    bad = [(dict(fit='fill'), 'fit'),
           (dict(top_pct_lim=(0.1, 0.1)), 'top_pct_lim'),  # needs fit='stretch'
           (dict(zoom_lim=(0.9, 1.1)), 'zoom_lim'),  # needs fit='stretch'
           (dict(fit='stretch', bot_pct_lim=(0.0, 0.1)), 'bot_pct_lim'),
           (dict(fit='stretch', top_pct_lim=(0.5, 1.0)), 'top_pct_lim'),
           (dict(fit='stretch', top_pct_lim=(0.2, 0.1)), 'top_pct_lim'),
           (dict(fit='stretch', zoom_lim=(0.0, 1.0)), 'zoom_lim'),
           (dict(fit='stretch', zoom_lim=(1.1,)), 'zoom_lim')]
    for kwargs, name in bad:
        with pytest.raises(ValueError, match=name):
            build(dict(type='GaussianLSSImageAug', **kwargs))
    with pytest.raises(ValueError, match='zoom_lim'):  # nothing left to show
        build(dict(type='GaussianLSSImageAug', fit='stretch', zoom_lim=(4.0, 4.0)))(
            dict(img=[np.zeros((90, 160, 3), np.uint8)]))


def _coded_image(height: int, width: int) -> np.ndarray:
    """(H, W, 2) float32 image whose pixel (i, j) holds (i, j)."""
    jj, ii = np.meshgrid(np.arange(width), np.arange(height))
    return np.stack([ii, jj], axis=-1).astype(np.float32)


def _source_of_each_output_pixel(affine: np.ndarray, out_size: tuple[int, int]):
    """Continuous source position (u, v) of every output pixel centre under ``affine``."""
    inv = np.linalg.inv(affine)
    jj, ii = np.meshgrid(np.arange(out_size[1]) + 0.5, np.arange(out_size[0]) + 0.5)
    return (inv[0, 0] * jj + inv[0, 1] * ii + inv[0, 2],
            inv[1, 0] * jj + inv[1, 1] * ii + inv[1, 2])


def _authors_aug(config: str, test_mode: bool) -> dict:
    cfg = Config.fromfile(str(REPO / config))
    pipe = (cfg.test_dataloader if test_mode else cfg.train_dataloader).dataset.pipeline
    (aug,) = [t for t in pipe if t.type == 'GaussianLSSImageAug']
    return aug.to_dict()


@pytest.mark.parametrize('config,size,rows,cols', [
    # scale 0.301: newW = floor(481.6) = 481, newH = floor(270.9) = 270, cut floor(0.17 * 270) = 45
    # rows: (270.9 + 45 -+ 225) / (2 * 0.301) = 151.0 .. 898.50; cols (481.6 -+ 481) / 0.602
    (BASE_DATA, (224, 480), (151.0, 898.50), (0.997, 1599.003)),
    # scale 0.5: newW 800, newH 450, cut floor(76.5) = 76: rows (450 + 76 -+ 374) / 1 = 152 .. 900
    (CFG_448, (448, 800), (152.0, 900.0), (0.0, 1600.0)),
])
def test_image_aug_authors_settings_at_test(config, size, rows, cols):
    """The configs' test stage shows the full width and the bottom ~83 % of the rows."""
    cfg = _authors_aug(config, test_mode=True)
    assert tuple(cfg['final_size']) == size and cfg['fit'] == 'stretch'
    res = build(cfg)(dict(img=[_coded_image(900, 1600)], img_aug_matrix=np.eye(4)[None]))
    a = res['img_aug_matrix'][0]
    (f_h, f_w), (top, bottom), (left, right) = size, rows, cols
    sx, sy = f_w / (right - left), f_h / (bottom - top)
    np.testing.assert_allclose([a[0, 0], a[1, 1]], [sx, sy], rtol=1e-4)
    np.testing.assert_allclose([a[0, 3], a[1, 3]], [-left * sx, -top * sy], atol=0.01)
    assert a[0, 1] == 0 and a[1, 0] == 0  # no rotation at test
    # the full source width lands on (or just past) the output width
    assert -0.5 < a[0, 3] <= 0.0 and f_w <= 1600 * a[0, 0] + a[0, 3] < f_w + 0.5
    out = res['img'][0]
    assert out.shape == (*size, 2)
    # nearest: output row i shows source row floor(top + (i + .5) / sy), column likewise
    i = np.array([0, size[0] // 2, size[0] - 1])
    j = np.array([0, size[1] // 2, size[1] - 1])
    want_r = top + (i + 0.5) / sy
    want_c = left + (j + 0.5) / sx
    np.testing.assert_allclose(out[i, 0, 0], want_r, atol=1.0)
    np.testing.assert_allclose(out[0, j, 1], want_c, atol=1.0)
    if size == (224, 480):  # >= 0.16 px from ties: rows 152.67, 526.42, 896.84 -> floor
        assert out[i, 0, 0].tolist() == [152, 526, 896]  # columns 2.66, 801.66, 1597.34
        assert out[0, j, 1].tolist() == [2, 801, 1597]
    assert out[0, 0, 0] > 150 and out[-1, 0, 0] >= 896  # top 17 % cut, the bottom kept
    assert out[0, 0, 1] <= 2 and out[0, -1, 1] >= 1597  # full width


@pytest.mark.parametrize('config,scale', [(BASE_DATA, (0.294, 0.308)), (CFG_448, (0.495, 0.505))])
def test_image_aug_authors_train_draws(config, scale):
    """Training draws stay in the documented ranges and the region stays centred."""
    cfg = _authors_aug(config, test_mode=False)
    aug = build(cfg)
    np.random.seed(11)
    draws = [aug.sample_params(900, 1600) for _ in range(300)]
    s = np.array([d['resize'] for d in draws])
    zoom = np.array([d['zoom'] for d in draws])
    rot = np.array([d['rotate'] for d in draws])
    lo, hi = scale
    assert lo <= s.min() < lo + 0.1 * (hi - lo) and hi - 0.1 * (hi - lo) < s.max() <= hi
    assert 0.95 <= zoom.min() < 0.96 and 1.04 < zoom.max() <= 1.05
    assert -2.5 <= rot.min() < -2.2 and 2.2 < rot.max() <= 2.5
    assert not any(d['flip'] for d in draws)
    for d, si, z in zip(draws, s, zoom):
        new_h = math.floor(900 * si)
        assert d['top_cut'] == math.floor(0.17 * new_h)
        left, top, right, bottom = d['region']
        assert abs((left + right) / 2 - 800) < 1e-6  # centred horizontally
        # the zoom adds (1 - zoom) / 2 of the kept size on each side, in whole pixels
        assert abs((bottom - top) * si - (new_h - d['top_cut']) * (2 - z)) <= 2.0 + 1e-6
        assert abs((right - left) * si - math.floor(1600 * si) * (2 - z)) <= 2.0 + 1e-6
        # centred on the rows below the cut
        assert abs((top + bottom) / 2 * si - (900 * si + d['top_cut']) / 2) < 1e-6


@pytest.mark.parametrize('cfg', [
    dict(final_size=(224, 480), fit='stretch', resize_lim=(0.294, 0.308),
         top_pct_lim=(0.17, 0.17), zoom_lim=(0.95, 1.05), rot_lim=(-2.5, 2.5)),
    dict(final_size=(250, 400), fit='stretch', resize_lim=(0.8, 0.8), zoom_lim=(0.7, 0.7),
         rot_lim=(20.0, 20.0), rand_flip=True, flip_prob=1.0, pad_value=-1.0),
    dict(final_size=(256, 704), resize_lim=(0.38, 0.55), rot_lim=(-5.4, 5.4), rand_flip=True,
         pad_value=-1.0),
])
def test_image_aug_nearest_samples_the_whole_affine(cfg):
    """'nearest': output pixel = source pixel floor(A^-1 (centre)), outside = pad_value."""
    np.random.seed(2)
    src = _coded_image(900, 1600)
    aug = build(dict(type='GaussianLSSImageAug', interpolation='nearest', **cfg))
    res = aug(dict(img=[src, src.copy()], img_aug_matrix=np.tile(np.eye(4), (2, 1, 1))))
    for v in range(2):
        m = res['img_aug_matrix'][v]
        affine = np.array([[m[0, 0], m[0, 1], m[0, 3]], [m[1, 0], m[1, 1], m[1, 3]], [0, 0, 1]])
        u, w = _source_of_each_output_pixel(affine, cfg['final_size'])
        out = res['img'][v]
        # leave out centres within 0.01 px of a pixel border (the warp is fixed point)
        clear = np.minimum(np.abs(u - np.round(u)), np.abs(w - np.round(w))) > 0.01
        inside = (u >= 0) & (u < 1600) & (w >= 0) & (w < 900)
        sel = clear & inside
        assert clear.mean() > 0.9 and sel.mean() > 0.3
        np.testing.assert_array_equal(out[sel, 0], np.floor(w[sel]))
        np.testing.assert_array_equal(out[sel, 1], np.floor(u[sel]))
        assert np.all(out[clear & ~inside] == cfg.get('pad_value', 0.0))
        # every output pixel is a source pixel (or the fill): no blending
        ok = ((out[..., 0] == np.round(out[..., 0])) & (out[..., 1] == np.round(out[..., 1])))
        assert ok.all()


def test_image_aug_nearest_matches_pil_affine_sampling():
    """The authors resample with PIL's affine transform (nearest): same pixels, bar ties."""
    pil_image = pytest.importorskip('PIL.Image')
    np.random.seed(4)
    rng = np.random.RandomState(0)
    src = rng.randint(0, 256, (900, 1600, 3)).astype(np.uint8)
    aug = build(dict(type='GaussianLSSImageAug', final_size=(224, 480), fit='stretch',
                     resize_lim=(0.294, 0.308), top_pct_lim=(0.17, 0.17),
                     zoom_lim=(0.95, 1.05), rot_lim=(-2.5, 2.5), interpolation='nearest'))
    res = aug(dict(img=[src], img_aug_matrix=np.eye(4)[None]))
    m = res['img_aug_matrix'][0]
    affine = np.array([[m[0, 0], m[0, 1], m[0, 3]], [m[1, 0], m[1, 1], m[1, 3]], [0, 0, 1]])
    inv = np.linalg.inv(affine)
    # PIL maps each output pixel centre (x + .5, y + .5) by the inverse and takes the pixel
    # containing it (pixel centres at +.5, as ours)
    pil = np.asarray(pil_image.fromarray(src).transform(
        (480, 224), pil_image.Transform.AFFINE, tuple(inv[:2].ravel())))
    u, w = _source_of_each_output_pixel(affine, (224, 480))
    clear = np.minimum(np.abs(u - np.round(u)), np.abs(w - np.round(w))) > 0.01
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(res['img'][0][clear], pil[clear])


# --------------------------------------------------------------------- BEV augmentation
def _boxes(arr) -> LiDARInstance3DBoxes:
    arr = np.asarray(arr, dtype=np.float32)
    return LiDARInstance3DBoxes(torch.from_numpy(arr), box_dim=arr.shape[1],
                                origin=(0.5, 0.5, 0.5))


BOXES = [[10.0, -20.0, -1.0, 4.5, 1.9, 1.6, 0.3, 1.0, 2.0],
         [-7.3, 12.2, -0.8, 0.7, 0.6, 1.7, -2.0, 0.0, 0.5],
         [25.1, 30.4, -1.2, 10.0, 2.5, 3.5, 1.2, -3.0, 0.0]]

BEV_AUGS = {
    'rotate': dict(rot_range=(0.7, 0.7)),
    'scale': dict(scale_ratio_range=(1.2, 1.2)),
    'translate': dict(translation_std=(1.0, 1.0, 0.2)),
    'flip_x': dict(flip_x_prob=1.0),
    'flip_y': dict(flip_y_prob=1.0),
    'all': dict(rot_range=(-0.5, 0.5), scale_ratio_range=(0.9, 1.1),
                translation_std=(0.5, 0.5, 0.1), flip_x_prob=0.5, flip_y_prob=1.0),
    'translate_uniform': dict(translation_range=(20.0, 30.0, 0.5)),
    'authors': dict(rot_range=(-0.3490659, 0.3490659), translation_range=(20.0, 30.0, 0.0)),
    'uniform_all': dict(rot_range=(-0.5, 0.5), scale_ratio_range=(0.9, 1.1),
                        translation_range=(3.0, 2.0, 0.5), flip_x_prob=1.0, flip_y_prob=0.5),
}


@pytest.mark.parametrize('name', list(BEV_AUGS))
def test_bev_aug_moves_boxes_and_keeps_projection(name):
    np.random.seed(5)
    boxes = _boxes(BOXES)
    corners0 = boxes.corners.numpy().reshape(-1, 3)
    centres0 = boxes.gravity_center.numpy()
    res = build(dict(type='GaussianLSSBEVAug', **BEV_AUGS[name]))(
        dict(gt_bboxes_3d=boxes, lidar_aug_matrix=np.eye(4)))
    m = res['lidar_aug_matrix']
    hom = lambda p: np.concatenate([p, np.ones((len(p), 1))], 1)  # noqa: E731
    # The augmented boxes are the original boxes mapped by lidar_aug_matrix.
    new = res['gt_bboxes_3d']
    np.testing.assert_allclose(new.gravity_center.numpy(), (hom(centres0) @ m.T)[:, :3],
                               atol=1e-4)
    want = (hom(corners0) @ m.T)[:, :3].reshape(-1, 8, 3)
    got = new.corners.numpy()
    for b in range(len(BOXES)):
        d = np.linalg.norm(got[b][:, None] - want[b][None], axis=-1)
        assert d.min(axis=1).max() < 1e-3  # same corner set (flips reorder corners)
    vel = np.asarray(BOXES)[:, 7:9] @ m[:2, :2].T
    np.testing.assert_allclose(new.tensor[:, 7:9].numpy(), vel, atol=1e-5)
    # A point of the augmented frame projects where the original point projected.
    k, e = front_camera()
    k4 = np.eye(4)
    k4[:3, :3] = k
    uv0, d0 = project_points_np(POINT, k4 @ e)
    p_aug = (hom(POINT) @ m.T)[:, :3]
    uv1, d1 = project_points_np(p_aug, k4 @ e, None, m)
    np.testing.assert_allclose(uv1, uv0, atol=1e-9)
    np.testing.assert_allclose(d1, d0, atol=1e-9)


def test_bev_aug_composes_and_test_mode_identity():
    res = dict(gt_bboxes_3d=_boxes(BOXES), lidar_aug_matrix=bev_aug_matrix(rotation=0.2))
    out = build(dict(type='GaussianLSSBEVAug', rot_range=(0.3, 0.3)))(res)
    np.testing.assert_allclose(out['lidar_aug_matrix'], bev_aug_matrix(rotation=0.5), atol=1e-12)
    out = build(dict(type='GaussianLSSBEVAug', rot_range=(0.3, 0.3), test_mode=True))(
        dict(gt_bboxes_3d=_boxes(BOXES)))
    np.testing.assert_allclose(out['lidar_aug_matrix'], np.eye(4))
    with pytest.raises(ValueError, match='flip_x_prob'):
        build(dict(type='GaussianLSSBEVAug', flip_x_prob=2.0))


def test_bev_aug_uniform_translation_of_the_authors_config():
    """The new origin c = inv(M) @ 0 is uniform in +-20 m x / +-30 m y, whatever the yaw."""
    cfg = Config.fromfile(str(REPO / BASE_DATA))
    (train,) = [t for t in cfg.train_dataloader.dataset.pipeline if t.type == 'GaussianLSSBEVAug']
    (test,) = [t for t in cfg.test_dataloader.dataset.pipeline if t.type == 'GaussianLSSBEVAug']
    assert tuple(train.translation_range) == (20.0, 30.0, 0.0)
    assert tuple(train.rot_range) == pytest.approx((-math.radians(20), math.radians(20)))
    aug = build(train.to_dict())
    np.random.seed(8)
    n = 4000
    centres, yaws = [], []
    for _ in range(n):
        p = aug.sample_params()
        assert p['scale'] == 1.0 and not p['flip_x'] and not p['flip_y']
        m = bev_aug_matrix(**p)
        centres.append(np.linalg.inv(m)[:3, 3])
        yaws.append(p['rotation'])
    c, yaws = np.array(centres), np.array(yaws)
    assert np.abs(yaws).max() <= math.radians(20) + 1e-9 and np.abs(yaws).max() > 0.33
    for axis, r in ((0, 20.0), (1, 30.0)):
        x = c[:, axis]
        assert np.abs(x).max() <= r + 1e-9 and np.abs(x).max() > 0.98 * r
        assert abs(x.mean()) < 0.1 * r  # ~9 standard errors
        # uniform: each quarter of the range holds ~1/4 of the draws (+-0.008 std)
        hist = np.histogram(x, bins=4, range=(-r, r))[0] / n
        np.testing.assert_allclose(hist, 0.25, atol=0.05)
    np.testing.assert_array_equal(c[:, 2], 0.0)
    # translation before the rotation: the matrix's own translation leaves the box
    t = np.array([bev_aug_matrix(**aug.sample_params())[:2, 3] for _ in range(500)])
    assert (np.abs(t[:, 0]) > 20.0).any()
    # test mode: the identity
    res = build(test.to_dict())(dict(gt_bboxes_3d=_boxes(BOXES)))
    np.testing.assert_array_equal(res['lidar_aug_matrix'], np.eye(4))
    np.testing.assert_array_equal(res['pcd_trans'], 0.0)
    with pytest.raises(ValueError, match='translation_range'):
        build(dict(type='GaussianLSSBEVAug', translation_range=(1.0, -1.0, 0.0)))
    with pytest.raises(ValueError, match='translation_std.*translation_range'):
        build(dict(type='GaussianLSSBEVAug', translation_std=(1.0, 1.0, 0.0),
                   translation_range=(1.0, 1.0, 0.0)))


# -------------------------------------------------------------------------- BEV targets
SMALL = BEVGrid((-10.0, -10.0, 10.0, 10.0), 0.5)  # 40 x 40


def _bottom_corners(boxes: np.ndarray) -> np.ndarray:
    """(M, 4, 2) footprint corners from mmdet3d's own box corners, in cyclic order."""
    lidar = LiDARInstance3DBoxes(torch.as_tensor(np.asarray(boxes, np.float64)[:, :7]),
                                 origin=(0.5, 0.5, 0.5))
    c = lidar.corners.numpy()  # (M, 8, 3)
    out = []
    for k in range(len(c)):
        low = c[k][np.argsort(c[k][:, 2])[:4], :2]
        ang = np.arctan2(*(low - low.mean(0)).T[::-1])
        out.append(low[np.argsort(ang)])
    return np.stack(out)


def _official_loop(boxes, vis, grid, sigma=1.0):
    """The official rule written out on the full grid: OpenCV coordinates (integer = pixel
    centre), corners rounded and filled by cv2.fillPoly, each box overwriting offset and
    visibility, centerness max of Gaussians over every pixel (float64)."""
    h, w = grid.shape
    org = np.array([grid.x_min, grid.y_min])
    coords = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).astype(np.float64)
    seg = np.zeros((h, w), np.uint8)
    center = np.zeros((h, w))
    offset = np.zeros((h, w, 2))
    vis_map = np.zeros((h, w), np.uint8)
    buf = np.zeros((h, w), np.uint8)
    corners = _bottom_corners(boxes)
    for k in range(len(boxes)):
        a = (corners[k] - org) / grid.resolution - 0.5
        o = (np.asarray(boxes[k][:2]) - org) / grid.resolution - 0.5
        buf.fill(0)
        cv2.fillPoly(buf, [np.round(a).astype(np.int32)], 1, cv2.LINE_8)
        m = buf > 0
        seg[m] = 1
        off = o - coords
        offset[m] = off[m]
        vis_map[m] = vis[k]
        center = np.maximum(center, np.exp(-(off ** 2).sum(-1) / (2 * sigma ** 2)))
    return dict(seg=seg, center=center, offset=offset.transpose(2, 0, 1), visibility=vis_map)


def _random_boxes(rng, n, grid, size=(0.2, 6.0)):
    lo, hi = np.array(grid.bev_range[:2]) - 3.0, np.array(grid.bev_range[2:]) + 3.0
    xy = rng.uniform(lo, hi, (n, 2))  # some centres off the grid, some boxes on its edges
    lw = rng.uniform(*size, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, (n, 1))
    return np.concatenate([xy, np.zeros((n, 1)), lw, np.ones((n, 1)), yaw], 1)


def test_bev_targets_fillpoly_axis_aligned_box_by_hand():
    # 4 m x 2 m at (0.1, -0.1): u in [16.2, 24.2], v in [17.8, 21.8] (pixel units), i.e.
    # OpenCV corners (15.7 | 23.7, 17.3 | 21.3) -> rounded (16 | 24, 17 | 21)
    box = np.array([[0.1, -0.1, 0.0, 4.0, 2.0, 1.5, 0.0]])
    t = rasterize_bev_targets(box, np.array([3]), SMALL)
    want = np.zeros((40, 40), np.uint8)
    want[17:22, 16:25] = 1  # boundary rows/columns included: 5 x 9 pixels
    np.testing.assert_array_equal(t['seg'], want)
    # row 17 and column 24 have their centres outside the box: only the boundary rule sets them
    assert t['seg'][17, 16:25].all() and t['seg'][17:22, 24].all()
    np.testing.assert_array_equal(t['visibility'], 3 * want)
    rr, cc = np.mgrid[0:40, 0:40]
    np.testing.assert_allclose(t['offset'][0], want * (20.2 - (cc + 0.5)), atol=1e-5)
    np.testing.assert_allclose(t['offset'][1], want * (19.8 - (rr + 0.5)), atol=1e-5)
    # centerness over the whole grid: also one row below the box, d^2 = 0.3^2 + 2.7^2
    assert t['center'][19, 20] == pytest.approx(math.exp(-0.09), rel=1e-6)
    assert t['seg'][22, 20] == 0
    assert t['center'][22, 20] == pytest.approx(math.exp(-(0.09 + 7.29) / 2), rel=1e-5)
    assert t['center'][22, 20] > 0.02
    # 'box' extent: the same values on the box's pixels, 0 elsewhere
    tb = rasterize_bev_targets(box, np.array([3]), SMALL, center_extent='box')
    np.testing.assert_array_equal(tb['center'], t['center'] * want)
    np.testing.assert_array_equal(tb['seg'], t['seg'])
    # the exact-footprint rule keeps the 4 x 8 pixels whose centres are inside
    tc = rasterize_bev_targets(box, np.array([3]), SMALL, fill_rule='center_inside')
    assert tc['seg'].sum() == 32 and tc['seg'][18:22, 16:24].all()


def test_bev_targets_fillpoly_rounds_half_to_even():
    # corners exactly half-way between OpenCV integers: (15.5 | 24.5, 17.5 | 20.5) round as
    # numpy does, half to even, to (16 | 24, 18 | 20)
    box = np.array([[0.25, -0.25, 0.0, 4.5, 1.5, 1.0, 0.0]])
    t = rasterize_bev_targets(box, np.array([1]), SMALL)
    want = np.zeros((40, 40), np.uint8)
    want[18:21, 16:25] = 1
    np.testing.assert_array_equal(t['seg'], want)


def test_bev_targets_fillpoly_rotated_diamond_by_hand():
    # a square turned by 45 deg, centre on pixel (20, 20), corners 5 pixels away along the
    # axes: OpenCV corners (25, 20), (20, 25), (15, 20), (20, 15); the fill is the L1 ball
    x = SMALL.x_min + 20.5 * SMALL.resolution
    side = 2.5 * math.sqrt(2.0)
    box = np.array([[x, x, 0.0, side, side, 1.0, math.pi / 4]])
    t = rasterize_bev_targets(box, np.array([2]), SMALL)
    rr, cc = np.mgrid[0:40, 0:40]
    want = (np.abs(rr - 20) + np.abs(cc - 20) <= 5).astype(np.uint8)
    assert want.sum() == 61
    np.testing.assert_array_equal(t['seg'], want)
    np.testing.assert_allclose(t['offset'][0], want * (20 - cc), atol=1e-5)
    np.testing.assert_allclose(t['offset'][1], want * (20 - rr), atol=1e-5)
    # the same integer corners given straight to cv2.fillPoly
    direct = np.zeros((40, 40), np.uint8)
    cv2.fillPoly(direct, [np.array([[25, 20], [20, 25], [15, 20], [20, 15]], np.int32)], 1,
                 cv2.LINE_8)
    np.testing.assert_array_equal(t['seg'], direct)


@pytest.mark.parametrize('seed,sigma', [(0, 1.0), (1, 1.7), (2, 0.6)])
def test_bev_targets_fillpoly_match_official_loop(seed, sigma):
    rng = np.random.default_rng(seed)
    boxes = _random_boxes(rng, 40, SMALL)
    vis = rng.integers(1, 5, len(boxes))
    t = rasterize_bev_targets(boxes, vis, SMALL, sigma=sigma)
    ref = _official_loop(boxes, vis, SMALL, sigma)
    np.testing.assert_array_equal(t['seg'], ref['seg'])
    np.testing.assert_array_equal(t['visibility'], ref['visibility'])
    np.testing.assert_allclose(t['offset'], ref['offset'], atol=1e-5, rtol=0)
    np.testing.assert_allclose(t['center'], ref['center'], atol=1e-6, rtol=0)
    # the case mix is the one meant: overlaps, boxes cut by the grid edge, centres off the grid
    covered = np.zeros((40, 40), int)
    for k in range(len(boxes)):
        covered += _official_loop(boxes[k:k + 1], vis[k:k + 1], SMALL)['seg']
    assert (covered >= 2).sum() > 20
    assert (np.abs(boxes[:, :2]) > 10).any(axis=1).sum() >= 3
    assert t['seg'][[0, -1], :].any() or t['seg'][:, [0, -1]].any()
    # centerness is non-zero around the boxes, not only on them
    assert (t['center'][t['seg'] == 0] > 1e-2).sum() > 10


def test_bev_targets_grid_centerness_far_from_boxes():
    # a lone small box: the Gaussian tail beyond the box, and 0 (to float32) far away
    box = np.array([[0.0, 0.0, 0.0, 0.4, 0.4, 1.0, 0.3]])
    for sigma in (1.0, 3.0):
        t = rasterize_bev_targets(box, np.array([1]), SMALL, sigma=sigma)
        q = SMALL.pixel_centers()
        d2 = ((q - box[0, :2]) ** 2).sum(-1) / SMALL.resolution ** 2
        np.testing.assert_allclose(t['center'], np.exp(-d2 / (2 * sigma ** 2)), atol=1e-6,
                                   rtol=0)
        assert t['seg'].sum() <= 4
        assert (t['center'] > 0.1).sum() > (8 if sigma == 1.0 else 100)


def test_bev_targets_overlap_fillpoly_last_box_wins():
    grid = BEVGrid((-10, -10, 10, 10), 0.5)
    boxes = np.array([[0.0, 0.0, 0, 6.0, 2.0, 1, 0.0], [2.0, 0.0, 0, 2.0, 2.0, 1, 0.0]])
    # pixel at x = 2.25, y = 0.25: in both boxes, nearer the second box's centre
    c, r = int((2.25 + 10) / 0.5), int((0.25 + 10) / 0.5)
    t = rasterize_bev_targets(boxes, np.array([1, 4]), grid)
    assert t['visibility'][r, c] == 4
    assert t['offset'][0, r, c] == pytest.approx((2.0 + 10) / 0.5 - (c + 0.5))
    t = rasterize_bev_targets(boxes[::-1], np.array([4, 1]), grid)
    assert t['visibility'][r, c] == 1
    assert t['offset'][0, r, c] == pytest.approx((0.0 + 10) / 0.5 - (c + 0.5))
    # the exact-footprint rule keeps the nearest centre whatever the order
    for order in ([0, 1], [1, 0]):
        tc = rasterize_bev_targets(boxes[order], np.array([1, 4])[order], grid,
                                   fill_rule='center_inside')
        assert tc['visibility'][r, c] == 4


@pytest.mark.parametrize('fill_rule', ['fillpoly', 'center_inside'])
def test_bev_targets_sub_pixel_boxes_leave_a_pixel(fill_rule):
    rng = np.random.default_rng(3)
    # pedestrians of 0.3 m (0.6 pixel) anywhere, and 0.2 m ones on a pixel centre, whose
    # four corners round to the same OpenCV point
    xy = np.concatenate([rng.uniform(-9, 9, (30, 2)),
                         SMALL.x_min + (rng.integers(2, 38, (10, 2)) + 0.5) * 0.5])
    size = np.r_[np.full(30, 0.3), np.full(10, 0.2)]
    for k in range(len(xy)):
        box = np.array([[xy[k, 0], xy[k, 1], 0, size[k], size[k], 1.7, rng.uniform(-3, 3)]])
        t = rasterize_bev_targets(box, np.array([2]), SMALL, fill_rule=fill_rule)
        c, r = (int(v) for v in np.floor(SMALL.metric_to_pixel(xy[k])))
        assert 1 <= t['seg'].sum() <= 4 and t['seg'][r, c] == 1, k
        assert t['visibility'][r, c] == 2
        if k >= 30 and fill_rule == 'fillpoly':
            assert t['seg'].sum() == 1


def test_bev_targets_center_inside_keeps_its_rule():
    grid = BEVGrid()
    # A 4 m x 2 m box at x = 10.1, y = -20.1, heading along x.
    t = rasterize_bev_targets(np.array([[10.1, -20.1, 0.0, 4.0, 2.0, 1.5, 0.0]]),
                              np.array([3]), grid, fill_rule='center_inside',
                              center_extent='box')
    rows, cols = np.nonzero(t['seg'])
    # pixel (r, c) centre: x = -50 + (c + .5) .5, y = -50 + (r + .5) .5
    xs, ys = -50 + (cols + 0.5) * 0.5, -50 + (rows + 0.5) * 0.5
    assert xs.min() > 8.1 and xs.max() < 12.1 and ys.min() > -21.1 and ys.max() < -19.1
    assert len(rows) == 8 * 4  # 4 m / 0.5 by 2 m / 0.5
    assert set(t['visibility'][rows, cols]) == {3} and t['visibility'].sum() == 3 * 32
    # offsets point at the centre in pixels: centre u = (10.1 + 50) / .5 = 120.2
    np.testing.assert_allclose(t['offset'][0, rows, cols], 120.2 - (cols + 0.5), atol=1e-5)
    np.testing.assert_allclose(t['offset'][1, rows, cols], 59.8 - (rows + 0.5), atol=1e-5)
    r, c = 59, 120  # the pixel holding the centre
    assert t['center'][r, c] == pytest.approx(math.exp(-(0.3 ** 2 + 0.3 ** 2) / 2), rel=1e-5)
    assert t['center'].max() == t['center'][r, c]
    assert t['center'][t['seg'] == 0].max() == 0
    # overlaps: nearest centre; a box covering no pixel centre keeps its centre pixel
    grid = BEVGrid((-10, -10, 10, 10), 0.5)
    boxes = np.array([[0.0, 0.0, 0, 6.0, 2.0, 1, 0.0], [2.0, 0.0, 0, 2.0, 2.0, 1, 0.0],
                      [5.1, 5.1, 0, 0.2, 0.2, 1, 0.0]])
    t = rasterize_bev_targets(boxes, np.array([1, 4, 2]), grid, fill_rule='center_inside',
                              center_extent='box')
    c, r = int((2.25 + 10) / 0.5), int((0.25 + 10) / 0.5)
    assert t['visibility'][r, c] == 4
    assert t['offset'][0, r, c] == pytest.approx((2.0 + 10) / 0.5 - (c + 0.5))
    assert t['visibility'][r, int((-2.25 + 10) / 0.5)] == 1
    ct, rt = int((5.1 + 10) / 0.5), int((5.1 + 10) / 0.5)
    assert t['seg'][rt, ct] == 1 and t['visibility'][rt, ct] == 2
    assert t['seg'].sum() == 12 * 4 + 1


@pytest.mark.parametrize('seed', [0, 1])
def test_bev_targets_center_inside_matches_brute_force(seed):
    """'center_inside' + 'box': pixel centres inside the box (box-local test), the centre
    pixel forced, the nearest centre on overlaps."""
    rng = np.random.default_rng(10 + seed)
    boxes = _random_boxes(rng, 30, SMALL, size=(0.2, 5.0))
    vis = rng.integers(1, 5, len(boxes))
    t = rasterize_bev_targets(boxes, vis, SMALL, fill_rule='center_inside',
                              center_extent='box')
    q = SMALL.pixel_centers()  # (H, W, 2) metres
    res = SMALL.resolution
    best = np.full((40, 40), np.inf)
    seg = np.zeros((40, 40), np.uint8)
    vis_ref = np.zeros((40, 40), np.uint8)
    off = np.zeros((2, 40, 40))
    for k, (x, y, _, l, w, _, yaw) in enumerate(boxes):
        d = q - (x, y)
        lx = d[..., 0] * math.cos(yaw) + d[..., 1] * math.sin(yaw)
        ly = -d[..., 0] * math.sin(yaw) + d[..., 1] * math.cos(yaw)
        m = (np.abs(lx) < l / 2) & (np.abs(ly) < w / 2)
        c, r = int(math.floor((x - SMALL.x_min) / res)), int(math.floor((y - SMALL.y_min) / res))
        if 0 <= r < 40 and 0 <= c < 40:
            m[r, c] = True
        d2 = (d ** 2).sum(-1) / res ** 2
        win = m & (d2 < best)
        seg[m] = 1
        best[win] = d2[win]
        vis_ref[win] = vis[k]
        off[:, win] = -d[win].T / res
    np.testing.assert_array_equal(t['seg'], seg)
    np.testing.assert_array_equal(t['visibility'], vis_ref)
    np.testing.assert_allclose(t['offset'], off, atol=1e-5, rtol=0)
    np.testing.assert_allclose(t['center'], np.where(seg > 0, np.exp(-best / 2), 0), atol=1e-6,
                               rtol=0)
    assert seg.sum() > 100


def test_bev_targets_transform_groups_and_errors():
    res = dict(gt_bboxes_3d=_boxes(BOXES),
               gt_category_names=np.array(['vehicle.car', 'human.pedestrian.adult',
                                           'movable_object.barrier']),
               gt_visibility=np.array([4, 2, 1]))
    out = build(dict(type='GaussianLSSBEVTargets'))(dict(res))
    assert out['gt_bev_seg'].shape == (2, 200, 200) and out['gt_bev_offset'].shape == (2, 2, 200,
                                                                                       200)
    assert out['bev_target_groups'] == ['vehicle', 'pedestrian']
    assert set(np.unique(out['gt_bev_visibility'][0])) == {0, 4}
    assert set(np.unique(out['gt_bev_visibility'][1])) == {0, 2}
    # the barrier is in no group
    c, r = int((25.1 + 50) / 0.5), int((30.4 + 50) / 0.5)
    assert out['gt_bev_seg'][:, r, c].sum() == 0
    # the default is the official rule; the options reach rasterize_bev_targets
    boxes = _boxes(BOXES).tensor.numpy().astype(np.float64)
    for kw in (dict(), dict(fill_rule='center_inside', center_extent='box')):
        o = build(dict(type='GaussianLSSBEVTargets', **kw))(dict(res))
        want = rasterize_bev_targets(boxes[:1], np.array([4]), BEVGrid(), **kw)
        np.testing.assert_array_equal(o['gt_bev_seg'][0], want['seg'])
        np.testing.assert_array_equal(o['gt_bev_center'][0], want['center'])
    assert "fill_rule='fillpoly'" in repr(build(dict(type='GaussianLSSBEVTargets')))
    bad = dict(res, gt_visibility=np.array([4, 2]))
    with pytest.raises(ValueError, match='box filter'):
        build(dict(type='GaussianLSSBEVTargets'))(bad)
    with pytest.raises(KeyError, match='gt_category_names'):
        build(dict(type='GaussianLSSBEVTargets'))(dict(gt_bboxes_3d=_boxes(BOXES)))
    with pytest.raises(ValueError, match='multiple of resolution'):
        build(dict(type='GaussianLSSBEVTargets', bev_range=(-50, -50, 50, 50.2)))
    with pytest.raises(ValueError, match='fill_rule'):
        build(dict(type='GaussianLSSBEVTargets', fill_rule='cv2'))
    with pytest.raises(ValueError, match='center_extent'):
        build(dict(type='GaussianLSSBEVTargets', center_extent='all'))
    with pytest.raises(ValueError, match='sigma'):
        build(dict(type='GaussianLSSBEVTargets', sigma=0.0))
    with pytest.raises(ValueError, match='fill_rule'):
        rasterize_bev_targets(boxes, np.ones(3), BEVGrid(), fill_rule='inside')
    with pytest.raises(ValueError, match='visibility'):
        rasterize_bev_targets(boxes, np.ones(2), BEVGrid())


# ----------------------------------------------------------------------------- map layers
EGO2GLOBAL = np.array([[math.cos(0.5), -math.sin(0.5), 0, 600.0],
                       [math.sin(0.5), math.cos(0.5), 0, 900.0], [0, 0, 1, 0], [0, 0, 0, 1]])
LIDAR2EGO = np.array([[0.0, 1.0, 0, 0.94], [-1.0, 0.0, 0, 0.0], [0, 0, 1, 1.84], [0, 0, 0, 1]])


def _global_of_bev(points_bev: np.ndarray, aug: np.ndarray) -> np.ndarray:
    hom = np.concatenate([points_bev, np.full((len(points_bev), 1), -1.84),
                          np.ones((len(points_bev), 1))], 1)
    return (hom @ np.linalg.inv(aug).T @ (EGO2GLOBAL @ LIDAR2EGO).T)[:, :2]


def _map_fixture(tmp_path):
    c = EGO2GLOBAL[:2, 3]
    square = c + np.array([[-30.3, -20.3], [25.1, -20.3], [25.1, 18.7], [-30.3, 18.7]])
    hole = c + np.array([[-5.2, -5.2], [5.3, -5.2], [5.3, 5.3], [-5.2, 5.3]])
    cross = c + np.array([[30.2, 30.2], [40.1, 30.2], [40.1, 35.1], [30.2, 35.1]])
    walk = c + np.array([[-45.1, 30.1], [-35.3, 30.1], [-35.3, 44.2], [-45.1, 44.2]])
    line = c + np.array([[-40.2, -40.3], [40.3, -30.1]])
    write_map(tmp_path, polygons=[(square, [hole]), (cross, []), (walk, [])], lines=[line],
              layer_of_polygon=['drivable_area', 'ped_crossing', 'walkway'],
              layer_of_line=['road_divider'])
    return dict(drivable_area=(square, hole), ped_crossing=cross, walkway=walk, divider=line)


def _map_results(aug=np.eye(4)):
    return dict(map_location='singapore-onenorth', ego2global=EGO2GLOBAL,
                lidar_points=dict(lidar2ego=LIDAR2EGO), lidar_aug_matrix=aug, token='s')


def _check_polygon_raster(raster, exterior, holes, aug, grid):
    centres = grid.pixel_centers().reshape(-1, 2)
    g = _global_of_bev(centres, aug)
    inside = MplPath(exterior).contains_points(g)
    for h in holes:
        inside &= ~MplPath(h).contains_points(g)
    # ignore pixels whose centre is within half a pixel of an edge (rasteriser ties)
    from shapely.geometry import Point, Polygon
    poly = Polygon(exterior, holes)
    got = raster.reshape(-1).astype(bool)
    bad = np.nonzero(got != inside)[0]
    for i in bad:
        assert poly.boundary.distance(Point(g[i])) < 0.5 * grid.resolution + 1e-6
    assert inside.sum() > 50


@pytest.mark.parametrize('aug', [np.eye(4), bev_aug_matrix(rotation=0.4, scale=1.1,
                                                           translation=(3.0, -2.0, 0.0),
                                                           flip_y=True)])
def test_map_layers_match_geometry(tmp_path, aug):
    geo = _map_fixture(tmp_path)
    tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path)))
    out = tf(_map_results(aug))
    assert out['gt_bev_map'].shape == (4, 200, 200) and out['gt_bev_map'].dtype == np.uint8
    assert out['bev_map_layers'] == ['drivable_area', 'ped_crossing', 'walkway', 'divider']
    grid = tf.grid
    _check_polygon_raster(out['gt_bev_map'][0], geo['drivable_area'][0],
                          [geo['drivable_area'][1]], aug, grid)
    _check_polygon_raster(out['gt_bev_map'][1], geo['ped_crossing'], [], aug, grid)
    _check_polygon_raster(out['gt_bev_map'][2], geo['walkway'], [], aug, grid)
    # divider: every set pixel lies within ~line_width pixels of the line, and the line is
    # continuous across the grid
    from shapely.geometry import LineString, Point
    line = LineString(geo['divider'])
    rr, cc = np.nonzero(out['gt_bev_map'][3])
    centres = grid.pixel_centers()[rr, cc]
    g = _global_of_bev(centres, aug)
    scale = np.sqrt(abs(np.linalg.det(aug[:2, :2])))
    dist_px = np.array([line.distance(Point(p)) for p in g]) * scale / grid.resolution
    assert dist_px.max() < 2.0 and len(rr) > 150


def test_map_layers_follow_bev_rotation_exactly(tmp_path):
    """A 90 degree BEV rotation permutes pixel centres: maps and targets rotate with it."""
    _map_fixture(tmp_path)
    rot = bev_aug_matrix(rotation=math.pi / 2)
    res0 = _map_results()
    res0.update(gt_bboxes_3d=_boxes(BOXES), gt_category_names=np.array(['vehicle.car'] * 3),
                gt_visibility=np.array([1, 2, 3]))
    res1 = dict(res0, lidar_aug_matrix=np.eye(4), gt_bboxes_3d=_boxes(BOXES))
    res1 = build(dict(type='GaussianLSSBEVAug', rot_range=(math.pi / 2, math.pi / 2)))(res1)
    np.testing.assert_allclose(res1['lidar_aug_matrix'], rot, atol=1e-12)
    stages = [dict(type='GaussianLSSMapLayers', data_root=str(tmp_path)),
              dict(type='GaussianLSSBEVTargets')]
    for cfg in stages:
        res0, res1 = build(cfg)(res0), build(cfg)(res1)
    w = 200
    r, c = np.mgrid[0:w, 0:w]
    # (x, y) -> (-y, x): pixel (r, c) -> (r' = c, c' = W - 1 - r)
    for key in ('gt_bev_map', 'gt_bev_seg', 'gt_bev_visibility'):
        a0, a1 = res0[key], res1[key]
        mismatch = (a1[:, c, w - 1 - r] != a0).mean()
        assert mismatch < 2e-3, (key, mismatch)
    assert res0['gt_bev_seg'].sum() > 0 and res0['gt_bev_map'][0].sum() > 0
    # cv2.fillPoly's scanline fill is not exactly symmetric under a 90 degree turn: a few
    # boundary pixels of the three boxes differ, nothing else
    seg0, seg1 = res0['gt_bev_seg'][0] > 0, res1['gt_bev_seg'][0][c, w - 1 - r] > 0
    assert (seg0 != seg1).sum() <= 6 and seg0.sum() > 150
    # the whole-grid centerness permutes with the pixel centres
    np.testing.assert_allclose(res1['gt_bev_center'][:, c, w - 1 - r], res0['gt_bev_center'],
                               atol=1e-6, rtol=0)
    # offsets rotate with the frame: (du, dv) -> (-dv, du)
    m = seg0 & seg1
    o0 = res0['gt_bev_offset'][0][:, m]
    o1 = res1['gt_bev_offset'][0][:, c[m], w - 1 - r[m]]
    np.testing.assert_allclose(o1, np.stack([-o0[1], o0[0]]), atol=1e-4)


def test_map_layers_errors(tmp_path):
    tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path)))
    with pytest.raises(FileNotFoundError, match=r'maps/expansion/singapore-onenorth\.json.*'
                                                r'map expansion'):
        tf(_map_results())
    with pytest.raises(KeyError, match='map_location'):
        tf(dict(_map_results(), map_location=None))
    with pytest.raises(ValueError, match='unknown map layer'):
        build(dict(type='GaussianLSSMapLayers', data_root='x', layers=('roads',)))


# A 5 x 5 grid of 1 m pixels on [0, 5) x [0, 5) with the BEV frame = the global frame: pixel
# (r, c) has its centre at (x, y) = (c + 0.5, r + 0.5), OpenCV coordinates are (x - 0.5, y - 0.5).
_SMALL = dict(bev_range=(0.0, 0.0, 5.0, 5.0), resolution=1.0)


def _small_results():
    return dict(map_location='singapore-onenorth', ego2global=np.eye(4),
                lidar_points=dict(lidar2ego=np.eye(4)), lidar_aug_matrix=np.eye(4), token='s')


def _block(rows, cols):
    m = np.zeros((5, 5), np.uint8)
    m[rows[0]:rows[1] + 1, cols[0]:cols[1] + 1] = 1
    return m


def test_map_polygon_fill_rules_by_hand(tmp_path):
    """x in [1.5, 3.5] (its left and right edges through pixel centres), y in [0.9, 2.6].

    center_inside: centres x = 1.5, 2.5 (3.5 is on the right edge: outside), y = 1.5, 2.5 ->
    rows 1-2, columns 1-2. fillpoly: OpenCV corners x - 0.5 = [1, 3], y - 0.5 = [0.4, 2.1],
    rounded to [0, 2]: rows 0-2, columns 1-3, the boundary included.
    The hole-only layer (walkway): exterior = the whole grid and more, hole [1.5, 3.5]^2.
    center_inside cuts the hole's centres 1.5, 2.5 (rows/columns 1-2); fillpoly clears the
    rounded hole [1, 3]^2 with its boundary, rows/columns 1-3.
    """
    rect = np.array([[1.5, 0.9], [3.5, 0.9], [3.5, 2.6], [1.5, 2.6]])
    outer = np.array([[-2.0, -2.0], [7.0, -2.0], [7.0, 7.0], [-2.0, 7.0]])
    hole = np.array([[1.5, 1.5], [3.5, 1.5], [3.5, 3.5], [1.5, 3.5]])
    write_map(tmp_path, polygons=[(rect, []), (outer, [hole])],
              layer_of_polygon=['ped_crossing', 'walkway'])
    out = {}
    for rule in ('center_inside', 'fillpoly'):
        tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path),
                        layers=('ped_crossing', 'walkway'), fill_rule=rule, **_SMALL))
        out[rule] = tf(_small_results())['gt_bev_map']
    np.testing.assert_array_equal(out['center_inside'][0], _block((1, 2), (1, 2)))
    np.testing.assert_array_equal(out['fillpoly'][0], _block((0, 2), (1, 3)))
    np.testing.assert_array_equal(out['center_inside'][1], 1 - _block((1, 2), (1, 2)))
    np.testing.assert_array_equal(out['fillpoly'][1], 1 - _block((1, 3), (1, 3)))
    # the default is the centre rule
    tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path),
                    layers=('ped_crossing', ), **_SMALL))
    np.testing.assert_array_equal(tf(_small_results())['gt_bev_map'][0],
                                  _block((1, 2), (1, 2)))
    assert tf.fill_rule == 'center_inside' and tf.line_vertices == 'subpixel'
    with pytest.raises(ValueError, match='fill_rule'):
        build(dict(type='GaussianLSSMapLayers', data_root='x', fill_rule='inside'))
    with pytest.raises(ValueError, match='line_vertices'):
        build(dict(type='GaussianLSSMapLayers', data_root='x', line_vertices='round'))


def test_map_line_vertices_by_hand(tmp_path):
    """A horizontal line y = 2.2 from x = 0.3 to 4.9: OpenCV y = 1.7. 'floor' draws it on row
    floor(1.7) = 1, 'subpixel' on the nearest row, 2. Thickness 2 (the devkit's) covers the
    row and its two neighbours: rows 0-2 ('floor') and 1-3 ('subpixel'), every column
    (the line starts at OpenCV x = -0.2, floor -1, and ends at 4.4, floor 4)."""
    write_map(tmp_path, lines=[np.array([[0.3, 2.2], [4.9, 2.2]])],
              layer_of_line=['lane_divider'])
    got = {}
    for rule in ('floor', 'subpixel'):
        for width in (1, 2):
            tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path),
                            layers=('lane_divider', ), line_vertices=rule, line_width=width,
                            **_SMALL))
            got[rule, width] = tf(_small_results())['gt_bev_map'][0]
    np.testing.assert_array_equal(got['floor', 1], _block((1, 1), (0, 4)))
    np.testing.assert_array_equal(got['subpixel', 1], _block((2, 2), (0, 4)))
    np.testing.assert_array_equal(got['floor', 2], _block((0, 2), (0, 4)))
    np.testing.assert_array_equal(got['subpixel', 2], _block((1, 3), (0, 4)))


def test_map_skip_invalid_polygons_as_the_devkit(tmp_path):
    """A self-intersecting (invalid) ring is skipped in ped_crossing with
    skip_invalid_polygons, never in drivable_area (the devkit checks validity in every
    polygon layer but drivable_area); without the option both are drawn."""
    bowtie = np.array([[0.5, 0.5], [4.5, 4.5], [4.5, 0.5], [0.5, 4.5]])
    write_map(tmp_path, polygons=[(bowtie, []), (bowtie, [])],
              layer_of_polygon=['ped_crossing', 'drivable_area'])
    for skip in (False, True):
        tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path),
                        layers=('ped_crossing', 'drivable_area'), fill_rule='fillpoly',
                        skip_invalid_polygons=skip, **_SMALL))
        m = tf(_small_results())['gt_bev_map']
        assert m[1].sum() > 0
        assert (m[0].sum() == 0) == skip
        if not skip:
            np.testing.assert_array_equal(m[0], m[1])


def test_map_devkit_options_equal_the_devkit_get_map_mask(tmp_path):
    """fill_rule='fillpoly', line_vertices='floor', line_width=2 and skip_invalid_polygons give
    the very pixels of ``NuScenesMap.get_map_mask`` (what the authors' code calls) when our grid
    is placed on the devkit's: its pixel j has its centre j / 2 m from the patch's corner, so
    the range starts a quarter metre (half a pixel) below -50 m. Geometry inside the patch (the
    devkit clips to it first, which only moves pixels on the border)."""
    from nuscenes.map_expansion.map_api import NuScenesMap

    rng = np.random.default_rng(3)
    centre = np.array([500.0, 700.0])

    def ring(cx, cy, r, k):
        a = np.sort(rng.uniform(0, 2 * np.pi, k))
        rad = r * rng.uniform(0.6, 1.0, k)
        return centre + np.stack([cx + rad * np.cos(a), cy + rad * np.sin(a)], 1)

    polygons = [(ring(-20.3, 10.1, 15.0, 9), [ring(-20.3, 10.1, 4.0, 5)]),
                (ring(12.7, -8.9, 9.0, 7), []), (ring(15.1, 25.3, 12.0, 11), []),
                (ring(-30.2, -30.4, 8.0, 6), [])]
    # x increasing: simple polylines (the devkit fails on the MultiLineString that shapely
    # makes of a self-intersecting one)
    lines = [centre + np.stack([np.sort(rng.uniform(-45, 45, k)), rng.uniform(-45, 45, k)], 1)
             for k in (6, 4)]
    layers = ['drivable_area', 'ped_crossing', 'walkway', 'carpark_area']
    write_map(tmp_path, polygons=polygons, lines=lines, layer_of_polygon=layers,
              layer_of_line=['road_divider', 'lane_divider'])
    names = tuple(layers) + ('road_divider', 'lane_divider')
    ref = NuScenesMap(dataroot=str(tmp_path), map_name='singapore-onenorth').get_map_mask(
        (centre[0], centre[1], 100.0, 100.0), 0.0, list(names), (200, 200))
    ego = np.eye(4)
    ego[:2, 3] = centre
    tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path), layers=names,
                    bev_range=(-50.25, -50.25, 49.75, 49.75), resolution=0.5,
                    fill_rule='fillpoly', line_vertices='floor', line_width=2,
                    skip_invalid_polygons=True))
    got = tf(dict(_small_results(), ego2global=ego))['gt_bev_map']
    for i, name in enumerate(names):
        assert ref[i].sum() > 100, name
        np.testing.assert_array_equal(got[i], ref[i], err_msg=name)
    # our defaults differ from it by boundary pixels only
    tf = build(dict(type='GaussianLSSMapLayers', data_root=str(tmp_path), layers=names,
                    bev_range=(-50.25, -50.25, 49.75, 49.75), resolution=0.5))
    ours = tf(dict(_small_results(), ego2global=ego))['gt_bev_map']
    assert 0 < (ours != ref).sum() < 0.5 * ref.sum()


# ------------------------------------------------------------------------------ packing
def test_full_pipeline_packs_documented_shapes(tmp_path):
    _map_fixture(tmp_path)
    images, _, _ = _write_views(tmp_path, n=6, size=(900, 1600))
    ann = dict(gt_bboxes_3d=_boxes(BOXES), gt_labels_3d=np.array([0, 7, 9]),
               visibility=np.array([4, 3, 1]),
               category_name=np.array(['vehicle.car', 'human.pedestrian.adult',
                                       'movable_object.barrier']))
    res = dict(_map_results(), images=images, ann_info=ann, sample_idx=0)
    pipeline = [dict(type='LoadGaussianLSSMultiViewImages'),
                dict(type='LoadGaussianLSSAnnotations3D'),
                dict(type='GaussianLSSImageAug', final_size=(224, 480)),
                dict(type='GaussianLSSBEVAug', rot_range=(-0.3, 0.3), flip_y_prob=0.5),
                dict(type='GaussianLSSBEVTargets'),
                dict(type='GaussianLSSMapLayers', data_root=str(tmp_path)),
                dict(type='PackGaussianLSSInputs')]
    for cfg in pipeline:
        res = build(cfg)(res)
    img = res['inputs']['img']
    assert img.shape == (6, 3, 224, 480) and img.dtype == torch.uint8
    ds = res['data_samples']
    bev = ds.gt_bev
    assert bev.seg.shape == (2, 200, 200) and bev.seg.dtype == torch.float32
    assert bev.center.shape == (2, 200, 200)
    assert bev.offset.shape == (4, 200, 200)
    assert bev.visibility.shape == (2, 200, 200) and bev.visibility.dtype == torch.int64
    assert bev.map.shape == (4, 200, 200)
    for key in ('cam2img', 'lidar2cam', 'lidar2img', 'img_aug_matrix', 'cam2lidar'):
        assert ds.metainfo[key].shape == (6, 4, 4), key
    assert ds.metainfo['lidar_aug_matrix'].shape == (4, 4)
    assert ds.metainfo['bev_target_groups'] == ['vehicle', 'pedestrian']
    assert ds.metainfo['map_location'] == 'singapore-onenorth'
    assert len(ds.gt_instances_3d.bboxes_3d) == 3
    assert ds.gt_instances_3d.labels_3d.tolist() == [0, 7, 9]
    # the packed vehicle target sits where the packed (augmented) car box is
    x, y = ds.gt_instances_3d.bboxes_3d.gravity_center[0, :2].tolist()
    assert bev.seg[0, int((y + 50) / 0.5), int((x + 50) / 0.5)] == 1


def test_bev_geometry_helpers():
    corners = box_bev_corners(np.array([[1.0, 2.0, 0, 4.0, 2.0, 1, math.pi / 2]]))
    np.testing.assert_allclose(corners[0], [[0, 4], [0, 0], [2, 0], [2, 4]], atol=1e-12)
    grid = BEVGrid()
    assert grid.shape == (200, 200)
    np.testing.assert_allclose(grid.pixel_centers()[3, 7], [-50 + 7.5 * 0.5, -50 + 3.5 * 0.5])
