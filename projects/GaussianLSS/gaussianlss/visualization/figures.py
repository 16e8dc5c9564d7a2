"""The picture of a test-loop output, prediction against ground truth
(:func:`result_figure`, drawn by ``GaussianLSSShowResultsHook``).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .drawing import (bev_panel, denormalize_images, draw_bev_boxes, draw_projected_boxes,
                      hstack_panels, tile_images, titled)

__all__ = ['result_figure', 'panels_of', 'gt_of_groups', 'PRED_COLOR', 'GT_COLOR']

# BGR of predicted and ground-truth boxes in :func:`result_figure` (red as the ground-truth
# outline of :func:`.drawing.bev_panel`)
PRED_COLOR = (0, 255, 0)
GT_COLOR = (0, 0, 255)


def panels_of(sample: Any) -> tuple[list[str], np.ndarray, np.ndarray | None]:
    """Names, (K, H, W) predictions and ground truth of a sample's object groups followed by
    its map layers (ground truth None when the sample has none for one of them)."""
    names, preds, gts = [], [], []
    pred_bev = sample.pred_bev
    if hasattr(pred_bev, 'seg'):
        groups = list(getattr(pred_bev, 'groups', [])) or \
            [f'group{i}' for i in range(len(pred_bev.seg))]
        names += groups
        preds.append(pred_bev.seg.detach().cpu().numpy())
        gts.append(gt_of_groups(sample, groups))
    if hasattr(pred_bev, 'map'):
        layers = list(getattr(pred_bev, 'map_layers', []))
        names += layers
        preds.append(pred_bev.map.detach().cpu().numpy())
        gt_layers = list(sample.metainfo.get('bev_map_layers', []))
        gt_map = sample.gt_bev.map.cpu().numpy() if 'gt_bev' in sample and \
            hasattr(sample.gt_bev, 'map') else None
        gts.append(None if gt_map is None or any(m not in gt_layers for m in layers) else
                   gt_map[[gt_layers.index(m) for m in layers]])
    gt = None if any(g is None for g in gts) else np.concatenate(gts)
    return names, np.concatenate(preds), gt


def gt_of_groups(sample: Any, groups: Sequence[str]) -> np.ndarray | None:
    """(G, H, W) ground truth of the predicted groups in their order (zeros for a group the
    targets lack), or None without ``gt_bev``."""
    if not groups or 'gt_bev' not in sample or not hasattr(sample.gt_bev, 'seg'):
        return None
    gt_groups = list(sample.metainfo.get('bev_target_groups', []))
    gt_all = sample.gt_bev.seg.cpu().numpy()
    return np.stack([gt_all[gt_groups.index(g)] if g in gt_groups else np.zeros_like(gt_all[0])
                     for g in groups])


def _box_array(boxes: Any) -> np.ndarray:
    """(M, >=7) numpy of mmdet3d boxes (``.tensor``), a tensor or an array."""
    t = getattr(boxes, 'tensor', boxes)
    t = t.detach().cpu().numpy() if hasattr(t, 'detach') else np.asarray(t)
    return t.reshape(len(t), -1) if len(t) else np.zeros((0, 7))


def result_figure(sample: Any, imgs: Any, score_thr: float = 0.1,
                  bev_range: Sequence[float] | None = None, cam_cols: int = 3,
                  bev_size: int | None = None) -> np.ndarray:
    """One picture of a test-loop output: prediction against ground truth, drawn in BEV.

    Detection (``pred_instances_3d``): the cameras with the predicted boxes projected, and a
    BEV panel of ``bev_range`` with the predicted footprints (green, score >= ``score_thr``)
    over the ground-truth ones (red, from ``eval_ann_info``; none on a split without
    annotations). Segmentation (``pred_bev``): per group the prediction with the ground-truth
    outline and the ground truth, as the tools' ``prediction_figure``
    (``projects.GaussianLSS.gaussianlss_tools.figures``). A sample with both gets both.

    Args:
        sample: a data sample returned by the model's ``test_step`` (boxes in the LiDAR frame
            of the sample, as the metrics read them).
        imgs: (N, 3, H, W) uint8 BGR camera images of the sample as the dataloader gave them
            (before the data preprocessor).
        score_thr: predicted boxes scoring below it are not drawn.
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres of the BEV panel (needed for
            detection).
        cam_cols: cameras per row.
        bev_size: height of the BEV panels (None: the camera grid's height).

    Returns:
        (H, W, 3) uint8 BGR picture.
    """
    from ..geometry import box_bev_corners, project_points_np

    has_det = 'pred_instances_3d' in sample
    has_seg = 'pred_bev' in sample and (hasattr(sample.pred_bev, 'seg') or
                                        hasattr(sample.pred_bev, 'map'))
    if not (has_det or has_seg):
        raise TypeError('result_figure: the data sample has neither pred_instances_3d nor '
                        'pred_bev.seg / .map (is it an output of the model\'s test_step?)')
    arr = imgs.detach().cpu().numpy() if hasattr(imgs, 'detach') else np.asarray(imgs)
    cams = denormalize_images(arr, None, None, rgb=False)
    panels = []
    cam_title = 'cameras (FL F FR / BL B BR)'
    if has_det:
        if bev_range is None:
            raise ValueError('result_figure: drawing boxes needs bev_range')
        pred = sample.pred_instances_3d
        boxes = _box_array(pred.bboxes_3d)
        scores = pred.scores_3d.detach().cpu().numpy().reshape(-1)
        keep = scores >= score_thr
        boxes = boxes[keep]
        ann = sample.get('eval_ann_info', None) if hasattr(sample, 'get') else None
        gt = _box_array(ann['gt_bboxes_3d']) if ann and 'gt_bboxes_3d' in ann else None
        meta = sample.metainfo
        if len(boxes) and 'lidar2img' in meta:
            # the predictions are in the sample's original LiDAR frame: no BEV augmentation
            uv, depth = project_points_np(_cuboid_corners(boxes), meta['lidar2img'],
                                          meta.get('img_aug_matrix'))
            cams = [draw_projected_boxes(im, uv[v].reshape(-1, 8, 2),
                                         depth[v].reshape(-1, 8), PRED_COLOR)
                    for v, im in enumerate(cams)]
            cam_title += ', green: predicted boxes'
        cam_grid = tile_images(cams, cam_cols)
        size = bev_size or cam_grid.shape[0]
        x0, y0, x1, y1 = (float(v) for v in bev_range)
        base = np.full((size, max(1, round(size * (x1 - x0) / (y1 - y0))), 3), 40, np.uint8)
        if gt is not None and len(gt):
            base = draw_bev_boxes(base, box_bev_corners(gt), bev_range, GT_COLOR)
        if len(boxes):
            base = draw_bev_boxes(base, box_bev_corners(boxes), bev_range, PRED_COLOR)
        gt_text = 'no gt' if gt is None else f'{len(gt)} gt'
        panels.append(titled(base, f'{len(boxes)} pred >= {score_thr:g}, {gt_text}'))
        cam_title += ' | BEV: green pred, red gt'
    else:
        cam_grid = tile_images(cams, cam_cols)
        size = bev_size or cam_grid.shape[0]
    if has_seg:
        groups, pred_seg, gt_seg = panels_of(sample)
        for i, g in enumerate(groups):
            gi = None if gt_seg is None else gt_seg[i]
            panels.append(titled(bev_panel(pred_seg[i], gi, size), f'pred {g} (red: gt)'))
            if gi is not None:
                panels.append(titled(bev_panel(gi, None, size), f'gt {g}'))
    return hstack_panels([titled(cam_grid, cam_title), *panels])


def _cuboid_corners(boxes: np.ndarray) -> np.ndarray:
    """(M * 8, 3) cuboid corners of ``(x, y, z, l, w, h, yaw, ...)`` LiDAR boxes (bottom
    centre ``z``), in the corner order of ``LiDARInstance3DBoxes.corners``."""
    from mmdet3d.structures import LiDARInstance3DBoxes
    import torch

    b = np.asarray(boxes, np.float32)
    return LiDARInstance3DBoxes(torch.from_numpy(b[:, :7].copy()), box_dim=7).corners.numpy() \
        .reshape(-1, 3)
