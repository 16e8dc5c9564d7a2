r"""Pictures of a model's prediction for one sample, and of a data sample for the browser
(``tools/misc/visualize.py``, ``tools/quickstart.py``, ``tools/misc/browse_dataset.py``).

:func:`predict_for_visualization` runs a model's ``predict_with_aux`` on a data batch and
gathers, per sample, what the pictures need: the input images, the predicted and ground-truth
BEV maps, and from the view transformer's aux of that forward the opacity, the depth uncertainty
``\sigma_d = \sqrt{\sum_i p_i (d_i - \bar d)^2}`` (metres) and, for GaussianLSS, the splatted
BEV Gaussians (means and covariances on the finest grid, recomputed from the same rays and
depth moments the forward used). :func:`prediction_figure` and :func:`data_sample_figure`
draw them with the plugin's :mod:`projects.GaussianLSS.gaussianlss.visualization.drawing`.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from projects.GaussianLSS.gaussianlss.engine import unwrap_model
from projects.GaussianLSS.gaussianlss.geometry import depth_moments
from projects.GaussianLSS.gaussianlss.structures import CameraInputs
from projects.GaussianLSS.gaussianlss.visualization.drawing import (
    bev_panel, calibration_panel, denormalize_images, draw_bev_boxes, draw_projected_boxes,
    gaussian_ellipse_panel, group_color, heat_panel, hstack_panels, tile_images,
    tint_low_opacity, titled, vstack_panels)
from projects.GaussianLSS.gaussianlss.visualization.figures import panels_of

__all__ = ['predict_for_visualization', 'prediction_figure', 'data_sample_figure']


def _depth_std(aux: Any, depth_bins: Any) -> np.ndarray | None:
    """(B, N, fH, fW) depth standard deviation in metres from a view transformer's aux, or
    None: ``aux.depth_var`` (what GaussianLSS splatted), else the distribution's
    (the plugin's ``geometry.depth_moments``, float64)."""
    if aux is None:
        return None
    if aux.depth_var is not None:
        return aux.depth_var.clamp_min(0).sqrt().float().cpu().numpy()
    if depth_bins is not None:
        _, var = depth_moments(aux.depth.double(), depth_bins)
        return var.clamp_min(0).sqrt().float().cpu().numpy()
    return None


def predict_for_visualization(model: Any, data: dict, with_gaussians: bool = True
                              ) -> list[dict]:
    """Run ``predict_with_aux`` on a collated batch and collect the per-sample picture inputs.

    Args:
        model: a ``GaussianLSSSegmentor``-like model (``data_preprocessor``,
            ``predict_with_aux``: the data samples and the view transformer's aux,
            ``view_transform``), possibly wrapped.
        data: a batch of the test dataloader (``inputs``, ``data_samples``).
        with_gaussians: also recompute the splatted BEV Gaussians (GaussianLSS only).

    Returns:
        One dict per sample: ``cams`` (N BGR uint8 images), ``pred`` and ``gt`` (G, H, W)
        numpy, ``groups`` (G names of ``pred``), ``opacity`` (N, fH, fW) or None,
        ``opacity_threshold`` (float or None), ``depth_range`` (metres or None),
        ``depth_std`` (N, fH, fW) metres or None,
        ``gaussians`` (dict ``means`` (K, 2), ``covs`` (K, 3) in finest-grid pixel units,
        ``opacity`` (K,), ``grid`` (H, W)) or None, ``metainfo`` and ``sample`` (the data
        sample with ``pred_bev``).
    """
    import torch

    model = unwrap_model(model)
    vt = getattr(model, 'view_transform', None)
    if vt is None:
        raise AttributeError(f'{type(model).__name__} has no view_transform to visualise')
    model.eval()
    with torch.no_grad():
        data = model.data_preprocessor(data, False)
        samples, aux = model.predict_with_aux(data['inputs'], data['data_samples'])
    prep = model.data_preprocessor
    mean = getattr(prep, 'mean', None)
    std = getattr(prep, 'std', None)
    rgb = bool(getattr(prep, '_channel_conversion', True))
    norm = (None, None) if mean is None or std is None else (
        mean.flatten().cpu().numpy(), std.flatten().cpu().numpy())
    depth_std = _depth_std(aux, getattr(vt, 'depth_bins', None))
    gauss = None
    if with_gaussians and hasattr(vt, 'error_tolerance') and aux is not None and \
            aux.depth_var is not None:
        imgs = data['inputs']['imgs']
        cameras = CameraInputs.from_metainfo(samples, imgs.shape[1], imgs.device)
        gauss = _bev_gaussians(vt, cameras, aux)
    out = []
    imgs = data['inputs']['imgs']
    for b, s in enumerate(samples):
        if 'pred_bev' not in s or not (hasattr(s.pred_bev, 'seg') or hasattr(s.pred_bev, 'map')):
            raise TypeError(f'{type(model).__name__}.predict gave no pred_bev.seg or .map: the '
                            'prediction pictures need a BEV segmentation model')
        groups, pred, gt = panels_of(s)
        g = None
        if gauss is not None:
            sel = gauss['batch_ids'] == b
            g = dict(means=gauss['means'][sel], covs=gauss['covs'][sel],
                     opacity=gauss['opacity'][sel], grid=gauss['grid'])
        out.append(dict(
            cams=denormalize_images(imgs[b].float().cpu().numpy(), *norm, rgb=rgb),
            pred=pred, gt=gt, groups=groups,
            opacity=None if aux is None or aux.opacity is None else
            aux.opacity[b].float().cpu().numpy(),
            opacity_threshold=getattr(vt, 'opacity_threshold', None),
            depth_range=getattr(vt, 'depth_range', None),
            depth_std=None if depth_std is None else depth_std[b],
            gaussians=g, metainfo=s.metainfo, sample=s))
    return out


def _bev_gaussians(vt: Any, cameras: CameraInputs, aux: Any) -> dict:
    """The retained Gaussians of a forward (its ``aux``) on the finest grid (numpy)."""
    import torch

    from projects.GaussianLSS.gaussianlss.view_transforms.gaussian_lss import \
        ray_gaussians_bev

    with torch.no_grad():
        mean, var = aux.depth_mean, aux.depth_var
        rays = vt.rays(mean.shape[-2:], cameras)
        rays = type(rays)(rays.origins.to(mean), rays.directions.to(mean))
        grid = tuple(vt.output_size)
        means, covs = ray_gaussians_bev(rays, mean, var, vt.error_tolerance, vt.bev_range,
                                        grid, vt.cov_dilation)
        opac = aux.opacity
        b = opac.shape[0]
        keep = (opac > vt.opacity_threshold).flatten()
        bids = torch.arange(b, device=opac.device).view(b, 1).expand(b, opac[0].numel())
    return dict(means=means.reshape(-1, 2)[keep].cpu().numpy(),
                covs=covs.reshape(-1, 3)[keep].cpu().numpy(),
                opacity=opac.flatten()[keep].float().cpu().numpy(),
                batch_ids=bids.flatten()[keep].cpu().numpy(), grid=grid)


def prediction_figure(vis: dict, cam_cols: int = 3, bev_size: int | None = None,
                      draw_ellipses: bool = False, max_ellipses: int = 400,
                      tint_threshold: float | None = None,
                      calibration: dict | None = None) -> np.ndarray:
    """One picture of a prediction (the paper's qualitative figure layout).

    Row 1: the cameras (front row FL F FR, back row BL B BR), low-opacity regions tinted
    magenta; per predicted group the prediction (red outline: ground truth) and the ground
    truth. Row 2: the depth standard deviation per feature pixel (same tiling as the cameras,
    inferno colours; brightest = the standard deviation of a uniform distribution over the
    depth range) and, with ``draw_ellipses``, the most opaque splatted Gaussians centred on
    the grid as 1-sigma ellipses over the prediction (title: drawn / all retained) and, with
    ``calibration``, the depth calibration curve against LiDAR.

    Args:
        vis: one element of :func:`predict_for_visualization`.
        cam_cols: cameras per row.
        bev_size: side of the BEV panels in pixels (None: the camera grid's height).
        draw_ellipses: draw the Gaussians (if ``vis['gaussians']``).
        max_ellipses: most ellipses drawn (the most opaque).
        tint_threshold: opacity below which image regions are tinted (None: the view
            transformer's ``opacity_threshold``; nothing is tinted without an opacity).
        calibration: a ``calibration_curve`` of :mod:`.depth_uncertainty` (keys
            ``expected``, ``observed``), drawn at the end of row 2 (a split's statistic, not
            this sample's).

    Returns:
        (H, W, 3) uint8 BGR picture.
    """
    cams = list(vis['cams'])
    op = vis.get('opacity')
    thr = tint_threshold if tint_threshold is not None else vis.get('opacity_threshold')
    tinted = op is not None and thr is not None
    if tinted:
        cams = [tint_low_opacity(c, o, float(thr)) for c, o in zip(cams, op)]
    cam_grid = tile_images(cams, cam_cols)
    size = bev_size or cam_grid.shape[0]
    cam_title = 'cameras (FL F FR / BL B BR)'
    if tinted:
        cam_title += f', magenta: opacity < {float(thr):g}'
    row1 = [titled(cam_grid, cam_title)]
    for i, g in enumerate(vis['groups']):
        gt = None if vis.get('gt') is None else vis['gt'][i]
        row1.append(titled(bev_panel(vis['pred'][i], gt, size), f'pred {g} (red: gt)'))
        if gt is not None:
            row1.append(titled(bev_panel(gt, None, size), f'gt {g}'))
    rows = [hstack_panels(row1)]
    row2 = []
    if vis.get('depth_std') is not None:
        h, w = cams[0].shape[:2]
        import cv2

        # one fixed colour scale: the standard deviation of a uniform depth distribution over
        # the depth range (no information) is the brightest colour
        rng = vis.get('depth_range')
        vmax = (rng[1] - rng[0]) / 12 ** 0.5 if rng is not None else float(
            np.percentile(vis['depth_std'], 99))
        tiles = []
        for t in vis['depth_std']:
            img, _ = heat_panel(t, vmax)
            tiles.append(cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST))
        row2.append(titled(tile_images(tiles, cam_cols),
                           f'depth std sigma_d per feature pixel (bright: {vmax:.1f} m)'))
    if draw_ellipses and vis.get('gaussians') is not None and vis['groups']:
        g = vis['gaussians']
        base = (bev_panel(vis['pred'][0], None, size) * 0.6).astype(np.uint8)
        panel = gaussian_ellipse_panel(base, g['grid'], g['means'], g['covs'], g['opacity'],
                                       max_num=max_ellipses)
        gh, gw = g['grid']
        m = g['means']
        on_grid = int(((m[:, 0] >= 0) & (m[:, 0] < gw) & (m[:, 1] >= 0) & (m[:, 1] < gh)).sum())
        row2.append(titled(panel, f'{min(on_grid, max_ellipses)}/{len(m)} Gaussians'))
    if calibration is not None:
        row2.append(titled(calibration_panel(calibration['expected'], calibration['observed'],
                                             size), 'depth calibration vs LiDAR'))
    if row2:
        rows.append(hstack_panels(row2))
    return vstack_panels(rows)


def data_sample_figure(results: dict, cam_cols: int = 3, bev_size: int | None = None,
                       class_names: Sequence[str] | None = None) -> np.ndarray:
    """The browser's picture of one pipeline output (before packing).

    Cameras with the projected 3D boxes (wireframes coloured by class), and per BEV target
    group and map layer its target with the box footprints.

    Args:
        results: the pipeline's dict before ``PackGaussianLSSInputs``: ``img`` (N BGR
            images), ``lidar2img``, ``img_aug_matrix`` (N, 4, 4), ``lidar_aug_matrix`` (4, 4),
            ``gt_bboxes_3d`` (LiDAR boxes, augmented frame), ``gt_labels_3d``, ``gt_bev_seg``
            (G, H, W) with ``bev_target_groups``, optional ``gt_bev_map`` (L, H, W) with
            ``bev_map_layers``, ``bev_range``.
        cam_cols: cameras per row.
        bev_size: side of the BEV panels (None: the camera grid's height).
        class_names: names of the label indices (for the legend of colours).

    Returns:
        (H, W, 3) uint8 BGR picture.
    """
    from projects.GaussianLSS.gaussianlss.geometry import box_bev_corners, project_points_np

    for key in ('img', 'lidar2img', 'img_aug_matrix'):
        if key not in results:
            raise KeyError(f'data_sample_figure: the pipeline output has no {key!r} '
                           '(run the loading and image transforms)')
    imgs = [np.ascontiguousarray(im[..., :3]).astype(np.uint8) for im in results['img']]
    boxes = results.get('gt_bboxes_3d')
    labels = np.asarray(results.get('gt_labels_3d', np.zeros(0, int))).reshape(-1)
    palette = [(0, 140, 255), (0, 60, 255), (0, 200, 255), (40, 40, 255), (0, 255, 200),
               (255, 0, 200), (200, 0, 255), (255, 80, 0), (128, 128, 128), (200, 200, 200)]
    colors = [palette[int(lab) % len(palette)] if lab >= 0 else (255, 255, 255)
              for lab in labels]
    laug = np.asarray(results.get('lidar_aug_matrix', np.eye(4)), np.float64)
    n_boxes = 0 if boxes is None else len(boxes)
    if n_boxes:
        corners = boxes.corners.numpy().reshape(-1, 3)  # (M*8, 3) augmented LiDAR frame
        uv, depth = project_points_np(corners, results['lidar2img'],
                                      results['img_aug_matrix'], laug)
        imgs = [draw_projected_boxes(im, uv[v].reshape(-1, 8, 2), depth[v].reshape(-1, 8),
                                     colors) for v, im in enumerate(imgs)]
    cam_grid = tile_images(imgs, cam_cols)
    size = bev_size or cam_grid.shape[0]
    panels = [titled(cam_grid, f'cameras with {n_boxes} projected boxes')]
    bev_range = results.get('bev_range')
    footprints = box_bev_corners(boxes.tensor.numpy()) if n_boxes else np.zeros((0, 4, 2))
    maps = []
    for key, names_key in (('gt_bev_seg', 'bev_target_groups'),
                           ('gt_bev_map', 'bev_map_layers')):
        if key in results:
            for name, m in zip(results.get(names_key, []), np.asarray(results[key])):
                maps.append((name, m))
    for name, m in maps:
        panel = bev_panel(m, None, size, color=group_color(name))
        if bev_range is not None and n_boxes:
            panel = draw_bev_boxes(panel, footprints, bev_range, colors)
        panels.append(titled(panel, f'{name} target + boxes'))
    pic = hstack_panels(panels)
    if class_names is not None and n_boxes:
        legend = np.zeros((18, pic.shape[1], 3), np.uint8)
        x = 4
        import cv2
        for lab in sorted({int(v) for v in labels if v >= 0}):
            name = class_names[lab] if lab < len(class_names) else str(lab)
            cv2.putText(legend, name, (x, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        palette[lab % len(palette)], 1, cv2.LINE_AA)
            x += 9 * len(name) + 10
        pic = vstack_panels([pic, legend], gap=0)
    return pic
