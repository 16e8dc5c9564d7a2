"""BEV target stage: per-class-group masks, centerness, centre offsets and visibility.

The targets of GaussianLSS/CVT (binary segmentation, centerness, offset to the object centre,
per-pixel visibility token), rasterised in mmdet3d's LiDAR frame on the grid of
``docs/architecture.md`` (row ``r`` <-> y, column ``c`` <-> x, pixel centre
``x = x_min + (c + 0.5) res``). Differences from the official code, which rasterises in an
ego frame with x forward and cv2-filled integer-rounded box corners: here the frame is the
(augmented) LiDAR frame, a pixel belongs to a box exactly when its centre is inside the box
footprint (:func:`..geometry.fill_polygons`), and the pixel holding a box's centre is always
marked, so boxes thinner than a pixel (pedestrians at 0.5 m) still leave a target.

For each group g and pixel p (pixel centre ``q_p`` in BEV pixel units):

* ``seg[g, p] = 1`` iff p lies in the footprint of a box of group g;
* among those boxes, ``k`` is the one whose centre ``o_k`` (BEV pixel units) is nearest;
* ``offset[g, :, p] = o_k - q_p`` (pixels; channel 0 along columns/x, 1 along rows/y);
* ``center[g, p] = exp(-|o_k - q_p|^2 / (2 sigma^2))`` (= the max over the boxes covering p);
* ``visibility[g, p]`` = the nuScenes visibility token (1-4) of box k, 0 where ``seg = 0``.

Outside every box all four are 0.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ..geometry import BEVGrid, box_bev_corners, fill_polygons

__all__ = ['GaussianLSSBEVTargets', 'rasterize_bev_targets', 'DEFAULT_BEV_GROUPS']

# nuScenes category-name prefixes of the BEV segmentation classes (docs/architecture.md):
# vehicle = car, truck, bus, trailer, construction, motorcycle, bicycle, emergency;
# pedestrian = every human.pedestrian.* category.
DEFAULT_BEV_GROUPS: dict[str, tuple[str, ...]] = {
    'vehicle': ('vehicle.',),
    'pedestrian': ('human.pedestrian.',),
}


def rasterize_bev_targets(boxes: np.ndarray, visibility: np.ndarray, grid: BEVGrid,
                          sigma: float = 1.0) -> dict[str, np.ndarray]:
    """Rasterise one class group of boxes onto ``grid``.

    Args:
        boxes: (M, >=7) ``(x, y, z, l, w, h, yaw)`` in the (augmented) LiDAR frame, metres and
            radians.
        visibility: (M,) int visibility tokens (1-4, 0 = unknown).
        grid: the BEV grid.
        sigma: centerness standard deviation in BEV pixels.

    Returns:
        dict with ``seg`` (H, W) uint8 {0, 1}, ``center`` (H, W) float32 in [0, 1],
        ``offset`` (2, H, W) float32 pixels, ``visibility`` (H, W) uint8.
    """
    h, w = grid.shape
    seg = np.zeros((h, w), np.uint8)
    center = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    vis_map = np.zeros((h, w), np.uint8)
    best = np.full((h, w), np.inf)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, boxes.shape[-1] if len(boxes) else 7)
    if len(boxes) == 0:
        return dict(seg=seg, center=center, offset=offset, visibility=vis_map)
    corners_px = grid.metric_to_pixel(box_bev_corners(boxes))  # (M, 4, 2) continuous (u, v)
    centres_px = grid.metric_to_pixel(boxes[:, :2])  # (M, 2)
    for k in range(len(boxes)):
        cu, cv_ = corners_px[k, :, 0], corners_px[k, :, 1]
        # Window of candidate pixels (pixel c covers [c, c+1) in u); skip boxes off the grid.
        c0, c1 = max(int(np.floor(cu.min())), 0), min(int(np.ceil(cu.max())), w)
        r0, r1 = max(int(np.floor(cv_.min())), 0), min(int(np.ceil(cv_.max())), h)
        if c0 >= c1 or r0 >= r1:
            continue
        buf = fill_polygons((h, w), [corners_px[k]], window=(r0, r1, c0, c1))
        cc, rc = int(np.floor(centres_px[k, 0])), int(np.floor(centres_px[k, 1]))
        if r0 <= rc < r1 and c0 <= cc < c1:
            buf[rc - r0, cc - c0] = True
        rr, cols = np.nonzero(buf)
        if len(rr) == 0:
            continue
        rr, cols = rr + r0, cols + c0
        du = centres_px[k, 0] - (cols + 0.5)
        dv = centres_px[k, 1] - (rr + 0.5)
        d2 = du * du + dv * dv
        seg[rr, cols] = 1
        closer = d2 < best[rr, cols]
        rr, cols, du, dv, d2 = rr[closer], cols[closer], du[closer], dv[closer], d2[closer]
        best[rr, cols] = d2
        offset[0, rr, cols] = du
        offset[1, rr, cols] = dv
        center[rr, cols] = np.exp(-d2 / (2.0 * sigma * sigma))
        vis_map[rr, cols] = int(visibility[k])
    return dict(seg=seg, center=center, offset=offset, visibility=vis_map)


@TRANSFORMS.register_module()
class GaussianLSSBEVTargets(BaseTransform):
    """Build the BEV segmentation targets from the (augmented) gt boxes.

    Reads ``gt_bboxes_3d`` (mmdet3d LiDAR boxes), ``gt_category_names`` (M,) and
    ``gt_visibility`` (M,) from :class:`LoadGaussianLSSAnnotations3D`. Run it after the BEV
    augmentation and before any box filter that drops boxes (``ObjectRangeFilter``,
    ``ObjectNameFilter``), because the filters do not filter the category/visibility arrays.

    Writes (G = number of groups, (H, W) = grid shape):
        - ``gt_bev_seg`` (G, H, W) uint8 {0, 1}
        - ``gt_bev_center`` (G, H, W) float32
        - ``gt_bev_offset`` (G, 2, H, W) float32, BEV pixels, channel 0 = x/column, 1 = y/row
        - ``gt_bev_visibility`` (G, H, W) uint8 (0 outside objects)
        - ``bev_target_groups`` list of G names, ``bev_range``, ``bev_resolution``

    Args:
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres in the LiDAR frame.
        resolution: metres per BEV pixel.
        groups: ordered mapping group name -> nuScenes category-name prefixes.
        sigma: centerness standard deviation in BEV pixels.
    """

    def __init__(self, bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 resolution: float = 0.5,
                 groups: Mapping[str, Sequence[str]] | None = None,
                 sigma: float = 1.0) -> None:
        self.grid = BEVGrid(tuple(bev_range), resolution)
        groups = DEFAULT_BEV_GROUPS if groups is None else groups
        if not groups:
            raise ValueError('groups must name at least one class group')
        self.groups = {str(k): tuple(v) for k, v in dict(groups).items()}
        for name, prefixes in self.groups.items():
            if not prefixes or not all(isinstance(p, str) and p for p in prefixes):
                raise ValueError(f'group {name!r} needs non-empty category prefixes, '
                                 f'got {prefixes!r}')
        if sigma <= 0:
            raise ValueError(f'sigma must be > 0 pixels, got {sigma}')
        self.sigma = float(sigma)

    def transform(self, results: dict) -> dict:
        for key in ('gt_bboxes_3d', 'gt_category_names', 'gt_visibility'):
            if key not in results:
                raise KeyError(f'GaussianLSSBEVTargets needs results[{key!r}]; run '
                               'LoadGaussianLSSAnnotations3D first')
        boxes_obj = results['gt_bboxes_3d']
        # Centre (x, y) of the box; z does not matter for the footprint.
        boxes = boxes_obj.tensor.detach().cpu().numpy().astype(np.float64)[:, :7]
        names = np.asarray(results['gt_category_names']).astype(str).reshape(-1)
        vis = np.asarray(results['gt_visibility']).reshape(-1)
        if not (len(boxes) == len(names) == len(vis)):
            raise ValueError(f'{len(boxes)} boxes but {len(names)} category names and '
                             f'{len(vis)} visibilities: a box filter ran before '
                             'GaussianLSSBEVTargets')
        out = {k: [] for k in ('seg', 'center', 'offset', 'visibility')}
        for prefixes in self.groups.values():
            sel = np.array([any(n.startswith(p) for p in prefixes) for n in names], dtype=bool)
            t = rasterize_bev_targets(boxes[sel] if len(boxes) else boxes,
                                      vis[sel] if len(vis) else vis, self.grid, self.sigma)
            for k in out:
                out[k].append(t[k])
        results['gt_bev_seg'] = np.stack(out['seg'])
        results['gt_bev_center'] = np.stack(out['center'])
        results['gt_bev_offset'] = np.stack(out['offset'])
        results['gt_bev_visibility'] = np.stack(out['visibility'])
        results['bev_target_groups'] = list(self.groups)
        results['bev_range'] = self.grid.bev_range
        results['bev_resolution'] = self.grid.resolution
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(bev_range={self.grid.bev_range}, '
                f'resolution={self.grid.resolution}, groups={self.groups}, sigma={self.sigma})')
