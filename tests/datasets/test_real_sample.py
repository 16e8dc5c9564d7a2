"""The data layer on the real nuScenes keyframe in ../shared (skipped without it)."""
from __future__ import annotations

import numpy as np
import pytest
from glss_data_helpers import CAMS

from projects.GaussianLSS.gaussianlss.geometry import project_points_np

VEHICLE_LABELS = {0, 1, 2, 3, 4, 5, 6}  # car .. motorcycle in mmdet3d's class order


def _lidar2img(cam: dict) -> np.ndarray:
    k = np.eye(4)
    k[:3, :3] = np.asarray(cam['cam2img'])
    return k @ np.asarray(cam['lidar2cam'])


def _match(info: dict, cam_name: str):
    """(instance index, cam_instance) pairs, matched by the box centre in the camera frame."""
    cam = info['images'][cam_name]
    l2c = np.asarray(cam['lidar2cam'])
    centres = np.array([b['bbox_3d'][:3] for b in info['instances']])
    in_cam = centres @ l2c[:3, :3].T + l2c[:3, 3]
    pairs = []
    for ci in info['cam_instances'][cam_name]:
        d = np.linalg.norm(in_cam - np.asarray(ci['bbox_3d'][:3]), axis=1)
        i = int(np.argmin(d))
        assert d[i] < 0.05, (cam_name, d[i])
        pairs.append((i, ci))
    return pairs


def test_projected_centres_hit_center_2d(real_sample):
    _, data = real_sample
    info = data['data_list'][0]
    n = 0
    for cam_name in CAMS:
        l2i = _lidar2img(info['images'][cam_name])
        for i, ci in _match(info, cam_name):
            uv, depth = project_points_np(np.array([info['instances'][i]['bbox_3d'][:3]]), l2i)
            np.testing.assert_allclose(uv[0], ci['center_2d'], atol=2e-3)
            assert depth[0] == pytest.approx(ci['depth'], abs=1e-3)
            n += 1
    assert n == sum(len(v) for v in info['cam_instances'].values()) == 84


def test_projected_boxes_hit_2d_boxes(real_sample):
    from mmdet3d.structures import LiDARInstance3DBoxes

    _, data = real_sample
    info = data['data_list'][0]
    boxes = LiDARInstance3DBoxes(np.array([b['bbox_3d'] for b in info['instances']]),
                                 origin=(0.5, 0.5, 0.5))
    corners = boxes.corners.numpy()  # (M, 8, 3)
    checked, worst = 0, 0.0
    for cam_name in CAMS:
        l2i = _lidar2img(info['images'][cam_name])
        for i, ci in _match(info, cam_name):
            uv, depth = project_points_np(corners[i], l2i)
            box = [uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()]
            # unclipped boxes only: every corner in front and inside the 1600x900 canvas
            if depth.min() > 0 and box[0] > 0 and box[1] > 0 and box[2] < 1600 and box[3] < 900:
                # the stored boxes come from the devkit's full 3D orientation; the v2 LiDAR box
                # keeps only the yaw, which moves the corners by a fraction of a pixel
                size = max(box[2] - box[0], box[3] - box[1])
                np.testing.assert_allclose(box, ci['bbox'], atol=0.5 + 0.05 * size)
                worst = max(worst, float(np.abs(np.subtract(box, ci['bbox'])).max()))
                checked += 1
    assert checked >= 20 and worst > 0


def _dataset(root, pipeline, **kwargs):
    from projects.GaussianLSS.gaussianlss.datasets import GaussianLSSNuScenesDataset

    prefix = dict(pts='', sweeps='', img='', **{c: '' for c in CAMS})
    # the keyframe's info file is mmdet3d's own (no visibility/category_name/map_location)
    kwargs.setdefault('require_gaussianlss_keys', False)
    return GaussianLSSNuScenesDataset(data_root=str(root),
                                      ann_file='n015-2018-07-24-11-22-45+0800.pkl',
                                      pipeline=pipeline, data_prefix=prefix, **kwargs)


def test_pipeline_on_real_images(real_sample):
    """BEVDet-style image aug + BEV aug on the real views: the chain stays exact."""
    root, data = real_sample
    info = data['data_list'][0]
    np.random.seed(11)
    pipeline = [dict(type='LoadGaussianLSSMultiViewImages', camera_order=list(CAMS)),
                dict(type='LoadGaussianLSSAnnotations3D', require_bev_meta=False),
                dict(type='GaussianLSSImageAug', final_size=(256, 704), resize_lim=(0.38, 0.55),
                     rot_lim=(-5.4, 5.4), rand_flip=True),
                dict(type='GaussianLSSBEVAug', rot_range=(-0.39, 0.39),
                     scale_ratio_range=(0.95, 1.05), translation_std=(0.5, 0.5, 0.1),
                     flip_x_prob=0.5, flip_y_prob=0.5),
                dict(type='GaussianLSSBEVTargets'),
                dict(type='PackGaussianLSSInputs')]
    ds = _dataset(root, pipeline, keep_empty_boxes=True)
    out = ds[0]
    assert out['inputs']['img'].shape == (6, 3, 256, 704)
    meta = out['data_samples'].metainfo
    boxes = out['data_samples'].gt_instances_3d.bboxes_3d
    assert len(boxes) == len(info['instances']) == 69  # keep_empty_boxes keeps all
    centres = boxes.gravity_center.numpy()
    for v, cam_name in enumerate(CAMS):
        for i, ci in _match(info, cam_name):
            # the augmented box centre, through the augmented chain ...
            uv, _ = project_points_np(centres[i:i + 1], meta['lidar2img'][v],
                                      meta['img_aug_matrix'][v], meta['lidar_aug_matrix'])
            # ... lands where the image augmentation moved the stored 2D centre
            a = meta['img_aug_matrix'][v]
            want = a[:2, :2] @ np.asarray(ci['center_2d']) + a[:2, 3]
            np.testing.assert_allclose(uv[0], want, atol=2e-3)
    # default filtering (num_lidar_pts > 0) drops the empty boxes
    ds_f = _dataset(root, pipeline)
    n_pts = sum(int(b['num_lidar_pts'] > 0) for b in info['instances'])
    assert len(ds_f[0]['data_samples'].gt_instances_3d.bboxes_3d) == n_pts < 69


def _fillpoly_reference(corners: np.ndarray, centres: np.ndarray) -> tuple[np.ndarray, ...]:
    """The official target rule on the 200 x 200 grid at 0.5 m, box by box on the full grid:
    OpenCV coordinates (integer = pixel centre), corners rounded, cv2.fillPoly, later boxes
    overwrite offset and owner. ``corners`` (M, 4, 2) metres in cyclic order, ``centres``
    (M, 2) metres. Returns seg (H, W), offset (2, H, W) and the owner box index (-1: none)."""
    import cv2

    seg = np.zeros((200, 200), np.uint8)
    offset = np.zeros((2, 200, 200))
    owner = np.full((200, 200), -1)
    rr, cc = np.mgrid[0:200, 0:200]
    for k in range(len(corners)):
        buf = np.zeros((200, 200), np.uint8)
        a = (corners[k] + 50.0) / 0.5 - 0.5
        cv2.fillPoly(buf, [np.round(a).astype(np.int32)], 1, cv2.LINE_8)
        m = buf > 0
        o = (centres[k] + 50.0) / 0.5 - 0.5
        seg[m] = 1
        offset[0][m] = (o[0] - cc)[m]
        offset[1][m] = (o[1] - rr)[m]
        owner[m] = k
    return seg, offset, owner


def test_bev_targets_of_real_boxes(real_sample):
    root, data = real_sample
    pipeline = [dict(type='LoadGaussianLSSAnnotations3D', require_bev_meta=False),
                dict(type='GaussianLSSBEVTargets'),
                dict(type='PackGaussianLSSInputs', keys=('gt_bboxes_3d', 'gt_labels_3d'))]
    out = _dataset(root, pipeline, keep_empty_boxes=True, test_mode=True)[0]
    bev = out['data_samples'].gt_bev
    boxes = out['data_samples'].gt_instances_3d.bboxes_3d
    labels = out['data_samples'].gt_instances_3d.labels_3d.numpy()
    xy = boxes.gravity_center[:, :2].numpy().astype(np.float64)
    # bottom corners from mmdet3d's own box corners (x0y0, x0y1, x1y1, x1y0: a cycle)
    corners = boxes.corners.numpy()[:, [0, 3, 7, 4], :2].astype(np.float64)
    groups = (np.isin(labels, list(VEHICLE_LABELS)), labels == 7)
    refs = []
    for group, sel in enumerate(groups):
        seg, offset, owner = _fillpoly_reference(corners[sel], xy[sel])
        np.testing.assert_array_equal(bev.seg[group].numpy(), seg)
        np.testing.assert_allclose(bev.offset[2 * group:2 * group + 2].numpy(), offset,
                                   atol=1e-4, rtol=0)
        np.testing.assert_array_equal(bev.visibility[group].numpy(), 4 * seg)
        # centerness: max of the boxes' Gaussians (sigma 1 pixel) over the whole grid, so
        # non-zero off the objects too
        q = np.stack(np.meshgrid(np.arange(200), np.arange(200)), -1) + 0.5  # (u, v)
        d2 = (((xy[sel] + 50.0) / 0.5)[:, None, None] - q[None]) ** 2
        want = np.exp(-d2.sum(-1) / 2).max(0)
        np.testing.assert_allclose(bev.center[group].numpy(), want, atol=1e-6, rtol=0)
        assert (bev.center[group][bev.seg[group] == 0] > 1e-3).sum() > 2 * sel.sum()
        refs.append(np.nonzero(sel)[0][owner] * (owner >= 0) - (owner < 0))
    rough_px = exact_px = 0.0
    hit = own = 0
    for k in range(len(boxes)):
        group = 0 if labels[k] in VEHICLE_LABELS else 1 if labels[k] == 7 else None
        x, y = xy[k]
        if group is None or not (-50 < x < 50 and -50 < y < 50):
            continue
        c, r = int((x + 50) / 0.5), int((y + 50) / 0.5)
        assert bev.seg[group, r, c] == 1, k
        assert bev.visibility[group, r, c] == 4  # require_bev_meta=False default
        assert bev.center[group, r, c] > np.exp(-0.5 / 2) - 1e-6
        if refs[group][r, c] == k:  # not covered by a later box of its group
            off = bev.offset[2 * group:2 * group + 2, r, c].numpy()
            assert np.hypot(*off) <= np.sqrt(0.5) + 1e-5
            np.testing.assert_allclose(
                off, [(x + 50) / 0.5 - (c + 0.5), (y + 50) / 0.5 - (r + 0.5)], atol=1e-4)
            own += 1
        if group == 0:
            # a filled rounded a x b pixel rectangle, boundary included: ~(a + 1)(b + 1)
            rough_px += float((boxes.tensor[k, 3] / 0.5 + 1) * (boxes.tensor[k, 4] / 0.5 + 1))
            exact_px += float(boxes.tensor[k, 3] * boxes.tensor[k, 4]) / 0.25
        hit += 1
    assert hit >= 20 and own >= hit - 6
    # the vehicle mask covers about the boxes' rounded area (no overlap between real vehicles)
    # and clearly more than their exact area (the boundary pixels)
    n_vehicle = float(bev.seg[0].sum())
    assert abs(n_vehicle - rough_px) < 0.1 * rough_px and n_vehicle > 1.2 * exact_px
    assert float(bev.seg.sum()) == float((bev.visibility > 0).sum())
