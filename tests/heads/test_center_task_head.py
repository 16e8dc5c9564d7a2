"""GaussianLSSBoxTaskHead, the CenterHead task head with one shared box branch: the maps a
CenterHead reads, its errors, and a CenterHead built with it fitting boxes it is shown."""
from __future__ import annotations

import math

import pytest
import torch

HEADS = dict(reg=(2, 2), height=(1, 2), dim=(3, 2), rot=(2, 2), vel=(2, 2), heatmap=(2, 2))


def _task_head(**kwargs):
    from mmdet3d.registry import MODELS

    cfg = dict(type='GaussianLSSBoxTaskHead', in_channels=8, heads=dict(HEADS), head_conv=16,
               final_kernel=3, init_bias=-2.19)
    cfg.update(kwargs)
    head = MODELS.build(cfg)
    head.init_weights()
    return head


def test_maps_match_separate_head_and_heatmap_prior():
    from mmdet3d.registry import MODELS

    head = _task_head()
    sep = MODELS.build(dict(type='SeparateHead', in_channels=8, heads=dict(HEADS), head_conv=16,
                            final_kernel=3))
    x = torch.randn(2, 8, 5, 7)
    out, want = head(x), sep(x)
    assert set(out) == set(want)
    for name in want:
        assert out[name].shape == want[name].shape, name
    # the focal-loss prior on the heatmap's last bias, as SeparateHead.init_weights sets it
    assert torch.all(head.heatmap[-1].bias == -2.19)
    # one hidden convolution for the five regressions instead of five
    assert len(head.box) == 2 and head.box[-1].out_channels == 10
    # every regression map is a slice of the one branch's output
    full = head.box(x)
    torch.testing.assert_close(torch.cat([out[n] for n in head.box_names], 1), full)


def test_box_head_conv_and_bad_heads():
    assert _task_head(box_head_conv=24).box[0].conv.out_channels == 24
    with pytest.raises(KeyError, match="'heatmap'"):
        _task_head(heads=dict(reg=(2, 2)))
    with pytest.raises(ValueError, match='only the heatmap'):
        _task_head(heads=dict(heatmap=(1, 2)))
    with pytest.raises(ValueError, match='init_cfg'):
        _task_head(init_cfg=dict(type='Kaiming'))


def _center_head():
    from mmdet3d.registry import MODELS

    voxel = [1.6, 1.6]
    pc_range = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
    return MODELS.build(dict(
        type='CenterHead', in_channels=16, share_conv_channel=16,
        tasks=[dict(num_class=1, class_names=['car']),
               dict(num_class=2, class_names=['pedestrian', 'traffic_cone'])],
        common_heads=dict(reg=(2, 2), height=(1, 2), dim=(3, 2), rot=(2, 2), vel=(2, 2)),
        bbox_coder=dict(type='CenterPointBBoxCoder', pc_range=pc_range[:2],
                        post_center_range=[-61.2, -61.2, -10.0, 61.2, 61.2, 10.0], max_num=100,
                        score_threshold=0.1, out_size_factor=1, voxel_size=voxel, code_size=9),
        separate_head=dict(type='GaussianLSSBoxTaskHead', init_bias=-2.19, final_kernel=3,
                           head_conv=16),
        loss_cls=dict(type='mmdet.GaussianFocalLoss', reduction='mean'),
        loss_bbox=dict(type='mmdet.L1Loss', reduction='mean', loss_weight=0.25),
        norm_bbox=True,
        train_cfg=dict(point_cloud_range=pc_range, grid_size=[64, 64, 1],
                       voxel_size=voxel + [8.0], out_size_factor=1, dense_reg=1,
                       gaussian_overlap=0.1, max_objs=100, min_radius=1,
                       code_weights=[1.0] * 8 + [0.2, 0.2]),
        test_cfg=dict(pc_range=pc_range[:2],
                      post_center_limit_range=[-61.2, -61.2, -10.0, 61.2, 61.2, 10.0],
                      max_per_img=100, max_pool_nms=False, min_radius=[4.0, 0.175],
                      score_threshold=0.1, out_size_factor=1, voxel_size=voxel,
                      nms_type='circle', pre_max_size=100, post_max_size=50, nms_thr=0.2)))


def test_center_head_with_it_fits_the_boxes_it_is_shown():
    """A CenterHead with this task head, trained on one fixed BEV feature map with a car and a
    pedestrian, decodes both back: centre within a cell, heading within 0.3 rad, size within
    15 %, velocity within 0.5 m/s. A head whose regressions did not reach CenterHead's loss
    (or reached it under other names) would not."""
    from mmdet3d.structures import LiDARInstance3DBoxes
    from mmengine.structures import InstanceData

    torch.manual_seed(0)
    head = _center_head()
    head.init_weights()
    x = torch.randn(1, 16, 64, 64)
    # x, y, z (bottom), l, w, h, yaw, vx, vy; labels: car 0, pedestrian 1
    boxes = torch.tensor([[10.3, -5.1, -1.0, 4.5, 1.9, 1.6, 2.4, 3.0, 1.0],
                          [-7.9, 12.5, -1.2, 0.7, 0.6, 1.8, -1.0, 0.0, 1.2]])
    gt = InstanceData(bboxes_3d=LiDARInstance3DBoxes(boxes, box_dim=9),
                      labels_3d=torch.tensor([0, 1]))
    opt = torch.optim.Adam(head.parameters(), lr=5e-3)
    first = None
    for _ in range(150):
        losses = head.loss_by_feat(head([x]), [gt])
        loss = sum(v for v in losses.values())
        first = float(loss) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.2 * first
    head.eval()
    with torch.no_grad():
        pred = head.predict_by_feat(head([x]), [dict(box_type_3d=LiDARInstance3DBoxes)])[0]
    for want, label in zip(boxes, (0, 1)):
        mine = pred.labels_3d == label
        assert mine.any(), f'no box of label {label}'
        best = pred.bboxes_3d.tensor[mine][pred.scores_3d[mine].argmax()]
        assert torch.dist(best[:2], want[:2]) < 1.6
        dyaw = (best[6] - want[6] + math.pi) % (2 * math.pi) - math.pi
        assert abs(float(dyaw)) < 0.3
        assert torch.all((best[3:6] / want[3:6] - 1).abs() < 0.15)
        assert torch.dist(best[7:9], want[7:9]) < 0.5
