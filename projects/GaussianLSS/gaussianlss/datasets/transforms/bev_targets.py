"""BEV target stage: per-class-group masks, centerness, centre offsets and visibility.

The targets of GaussianLSS/CVT/PointBeV (binary segmentation, centerness, offset to the object
centre, per-pixel visibility token), rasterised in mmdet3d's (augmented) LiDAR frame on the
grid of :class:`...geometry.BEVGrid` (row ``r`` <-> y, column ``c`` <-> x, pixel ``(r, c)`` has
its centre at ``q = (u, v) = (c + 0.5, r + 0.5)`` in continuous BEV pixel units, i.e.
``x = x_min + (c + 0.5) res``).

Notation: box ``k`` of a group has its footprint corners ``p_k^j`` (j = 1..4) and its centre
``o_k``, both in continuous BEV pixel units; ``P_k`` is the set of pixels the fill rule gives
the box.

Fill rules (``fill_rule``):

* ``'fillpoly'`` (default; the rule of the official GaussianLSS / CVT / PointBeV code): the
  corners go to OpenCV's convention, where pixel centres are integers, and are rounded,
  ``a_k^j = round(p_k^j - 0.5)`` (numpy rounding, half to even); ``P_k`` is what
  ``cv2.fillPoly`` (8-connected edges, ``cv2.LINE_8``) sets for the polygon ``a_k^1..a_k^4``
  on the (H, W) grid, boundary pixels included. A box thinner than a pixel still sets the
  pixels of its rounded corners, so every box whose rounded corners touch the grid leaves at
  least one pixel. Where boxes of a group overlap, offset and visibility are those of the box
  that comes **last** in the input order (the official code overwrites in drawing order).
* ``'center_inside'``: ``P_k`` = the pixels whose centre ``q`` lies inside the exact footprint
  (:func:`...geometry.fill_polygons`), plus the pixel ``(floor(o_v), floor(o_u))`` holding the
  centre, so boxes thinner than a pixel still leave a target. Where boxes overlap, offset and
  visibility are those of the box whose centre is **nearest** ``q`` (the first such box on a
  tie).

For each group and pixel ``p`` with centre ``q_p``, and ``k(p)`` the box chosen as above among
the boxes with ``p`` in ``P_k``:

* ``seg[p] = 1`` iff ``p`` is in some ``P_k``;
* ``offset[:, p] = o_{k(p)} - q_p`` (BEV pixels; channel 0 along columns/x, 1 along rows/y);
* ``visibility[p]`` = the nuScenes visibility token (1-4) of box ``k(p)``;

and all three are 0 where ``seg[p] = 0``. Centerness, with
``g_k(p) = exp(-|o_k - q_p|^2 / (2 sigma^2))`` (``center_extent``):

* ``'grid'`` (default; the official definition): ``center[p] = max_k g_k(p)`` over **every**
  pixel of the grid and every box of the group (non-zero around, and outside, the boxes; also
  the tails of boxes whose centre is off the grid). It is evaluated in a window of
  ``|du|, |dv| <= ceil(6 sigma)`` pixels around each centre; outside it ``g_k`` is below
  ``exp(-18) < 2e-8``, so the result is the full-grid maximum to within that.
* ``'box'``: ``center[p] = max_{k: p in P_k} g_k(p)``, 0 where ``seg[p] = 0``.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import BEVGrid, box_bev_corners, fill_polygons

__all__ = ['GaussianLSSBEVTargets', 'rasterize_bev_targets', 'DEFAULT_BEV_GROUPS',
           'FILL_RULES', 'CENTER_EXTENTS']

# nuScenes category-name prefixes of the BEV segmentation classes:
# vehicle = car, truck, bus, trailer, construction, motorcycle, bicycle, emergency;
# pedestrian = every human.pedestrian.* category.
DEFAULT_BEV_GROUPS: dict[str, tuple[str, ...]] = {
    'vehicle': ('vehicle.',),
    'pedestrian': ('human.pedestrian.',),
}

FILL_RULES = ('fillpoly', 'center_inside')
CENTER_EXTENTS = ('grid', 'box')

# Half-width of the centerness window in units of sigma: exp(-6^2 / 2) = 1.5e-8.
_CENTER_WINDOW_SIGMAS = 6.0


def _check_choice(name: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f'{name} must be one of {tuple(choices)}, got {value!r}')
    return value


def _fillpoly_pixels(corners_cv: np.ndarray, shape: tuple[int, int]
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``cv2.fillPoly`` sets for one polygon, rounded to integer pixel centres.

    Args:
        corners_cv: (K, 2) corners in OpenCV coordinates (integer = pixel centre), float.
        shape: ``(H, W)`` of the grid.

    Returns:
        ``(rows, cols)`` int arrays of the set pixels inside the grid.

    The fill is drawn into the sub-raster spanned by the rounded corners (clipped to the grid),
    with the corners shifted by whole pixels; an integer polygon's fill lies within the
    bounding box of its vertices, so this is the same set as a fill of the whole grid.
    """
    h, w = shape
    pts = np.round(corners_cv).astype(np.int64)
    c0, r0 = max(int(pts[:, 0].min()), 0), max(int(pts[:, 1].min()), 0)
    c1, r1 = min(int(pts[:, 0].max()), w - 1) + 1, min(int(pts[:, 1].max()), h - 1) + 1
    if c0 >= c1 or r0 >= r1:
        empty = np.zeros(0, np.int64)
        return empty, empty
    buf = np.zeros((r1 - r0, c1 - c0), np.uint8)
    local = (pts - np.array([c0, r0])).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(buf, [local], 1, lineType=cv2.LINE_8)
    rr, cc = np.nonzero(buf)
    return rr + r0, cc + c0


def _center_inside_pixels(corners_px: np.ndarray, centre_px: np.ndarray,
                          shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Pixels whose centre lies in the footprint, plus the pixel holding the box centre.

    Args:
        corners_px: (4, 2) footprint corners, continuous BEV pixel units ``(u, v)``.
        centre_px: (2,) box centre ``(u, v)``.
        shape: ``(H, W)`` of the grid.
    """
    h, w = shape
    cu, cv_ = corners_px[:, 0], corners_px[:, 1]
    # Window of candidate pixels (pixel c covers [c, c+1) in u).
    c0, c1 = max(int(np.floor(cu.min())), 0), min(int(np.ceil(cu.max())), w)
    r0, r1 = max(int(np.floor(cv_.min())), 0), min(int(np.ceil(cv_.max())), h)
    if c0 >= c1 or r0 >= r1:
        empty = np.zeros(0, np.int64)
        return empty, empty
    buf = fill_polygons((h, w), [corners_px], window=(r0, r1, c0, c1))
    cc, rc = int(np.floor(centre_px[0])), int(np.floor(centre_px[1]))
    if r0 <= rc < r1 and c0 <= cc < c1:
        buf[rc - r0, cc - c0] = True
    rr, cols = np.nonzero(buf)
    return rr + r0, cols + c0


def _max_gaussian_into(center: np.ndarray, centre_px: np.ndarray, sigma: float) -> None:
    """``center = max(center, exp(-|o - q|^2 / (2 sigma^2)))`` around one centre, in place.

    Evaluated on the pixels with ``|o_u - q_u|, |o_v - q_v| <= ceil(6 sigma)``; the Gaussian is
    separable, ``exp(-du^2 / 2s^2) exp(-dv^2 / 2s^2)``.
    """
    h, w = center.shape
    rad = math.ceil(_CENTER_WINDOW_SIGMAS * sigma)
    ou, ov = float(centre_px[0]), float(centre_px[1])
    # pixel centres q = c + 0.5 with |o - q| <= rad
    c0, c1 = max(math.ceil(ou - 0.5 - rad), 0), min(math.floor(ou - 0.5 + rad), w - 1) + 1
    r0, r1 = max(math.ceil(ov - 0.5 - rad), 0), min(math.floor(ov - 0.5 + rad), h - 1) + 1
    if c0 >= c1 or r0 >= r1:
        return
    du = ou - (np.arange(c0, c1) + 0.5)
    dv = ov - (np.arange(r0, r1) + 0.5)
    inv = 1.0 / (2.0 * sigma * sigma)
    g = np.exp(-dv * dv * inv)[:, None] * np.exp(-du * du * inv)[None, :]
    win = center[r0:r1, c0:c1]
    np.maximum(win, g.astype(np.float32), out=win)


def rasterize_bev_targets(boxes: np.ndarray, visibility: np.ndarray, grid: BEVGrid,
                          sigma: float = 1.0, fill_rule: str = 'fillpoly',
                          center_extent: str = 'grid') -> dict[str, np.ndarray]:
    """Rasterise one class group of boxes onto ``grid`` (rules: module docstring).

    Args:
        boxes: (M, >=7) ``(x, y, z, l, w, h, yaw)`` in the (augmented) LiDAR frame, metres and
            radians; their order decides overlaps under ``'fillpoly'`` (the last box wins).
        visibility: (M,) int visibility tokens (1-4, 0 = unknown).
        grid: the BEV grid.
        sigma: centerness standard deviation in BEV pixels (> 0).
        fill_rule: ``'fillpoly'`` or ``'center_inside'``, which pixels a box covers.
        center_extent: ``'grid'`` (Gaussians over the whole grid) or ``'box'`` (over the
            box's pixels only).

    Returns:
        dict with ``seg`` (H, W) uint8 {0, 1}, ``center`` (H, W) float32 in [0, 1],
        ``offset`` (2, H, W) float32 pixels, ``visibility`` (H, W) uint8.
    """
    _check_choice('fill_rule', fill_rule, FILL_RULES)
    _check_choice('center_extent', center_extent, CENTER_EXTENTS)
    if not sigma > 0:
        raise ValueError(f'sigma must be > 0 pixels, got {sigma}')
    h, w = grid.shape
    seg = np.zeros((h, w), np.uint8)
    center = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    vis_map = np.zeros((h, w), np.uint8)
    boxes = np.asarray(boxes, dtype=np.float64)
    boxes = boxes.reshape(-1, boxes.shape[-1] if len(boxes) else 7)
    visibility = np.asarray(visibility).reshape(-1)
    if len(visibility) != len(boxes):
        raise ValueError(f'visibility has {len(visibility)} entries for {len(boxes)} boxes')
    if len(boxes) == 0:
        return dict(seg=seg, center=center, offset=offset, visibility=vis_map)
    corners_px = grid.metric_to_pixel(box_bev_corners(boxes))  # (M, 4, 2) continuous (u, v)
    centres_px = grid.metric_to_pixel(boxes[:, :2])  # (M, 2)
    best = np.full((h, w), np.inf) if fill_rule == 'center_inside' else None
    inv_2s2 = 1.0 / (2.0 * sigma * sigma)
    for k in range(len(boxes)):
        if center_extent == 'grid':
            _max_gaussian_into(center, centres_px[k], sigma)
        if fill_rule == 'fillpoly':
            rr, cols = _fillpoly_pixels(corners_px[k] - 0.5, (h, w))
        else:
            rr, cols = _center_inside_pixels(corners_px[k], centres_px[k], (h, w))
        if len(rr) == 0:
            continue
        du = centres_px[k, 0] - (cols + 0.5)
        dv = centres_px[k, 1] - (rr + 0.5)
        d2 = du * du + dv * dv
        seg[rr, cols] = 1
        if center_extent == 'box':
            g = np.exp(-d2 * inv_2s2).astype(np.float32)
            center[rr, cols] = np.maximum(center[rr, cols], g)
        if best is not None:  # nearest centre wins (strictly nearer replaces)
            closer = d2 < best[rr, cols]
            rr, cols, du, dv, d2 = rr[closer], cols[closer], du[closer], dv[closer], d2[closer]
            best[rr, cols] = d2
        # 'fillpoly': every box overwrites, so the last one wins
        offset[0, rr, cols] = du
        offset[1, rr, cols] = dv
        vis_map[rr, cols] = int(visibility[k])
    return dict(seg=seg, center=center, offset=offset, visibility=vis_map)


@TRANSFORMS.register_module()
class GaussianLSSBEVTargets(BaseTransform):
    """Build the BEV segmentation targets from the (augmented) gt boxes.

    Reads ``gt_bboxes_3d`` (mmdet3d LiDAR boxes), ``gt_category_names`` (M,) and
    ``gt_visibility`` (M,) from :class:`LoadGaussianLSSAnnotations3D`. Run it after the BEV
    augmentation and before any box filter that drops boxes (``ObjectRangeFilter``,
    ``ObjectNameFilter``), because the filters do not filter the category/visibility arrays.
    Each group's boxes are drawn in their order in ``gt_bboxes_3d``.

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
        fill_rule: pixels of a box, ``'fillpoly'`` (official, default) or ``'center_inside'``
            (see :mod:`.bev_targets`).
        center_extent: centerness support, ``'grid'`` (official, default) or ``'box'``.
    """

    def __init__(self, bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 resolution: float = 0.5,
                 groups: Mapping[str, Sequence[str]] | None = None,
                 sigma: float = 1.0, fill_rule: str = 'fillpoly',
                 center_extent: str = 'grid') -> None:
        self.grid = BEVGrid(tuple(bev_range), resolution)
        groups = DEFAULT_BEV_GROUPS if groups is None else groups
        if not groups:
            raise ValueError('groups must name at least one class group')
        self.groups = {str(k): tuple(v) for k, v in dict(groups).items()}
        for name, prefixes in self.groups.items():
            if not prefixes or not all(isinstance(p, str) and p for p in prefixes):
                raise ValueError(f'group {name!r} needs non-empty category prefixes, '
                                 f'got {prefixes!r}')
        if not sigma > 0:
            raise ValueError(f'sigma must be > 0 pixels, got {sigma}')
        self.sigma = float(sigma)
        self.fill_rule = _check_choice('fill_rule', fill_rule, FILL_RULES)
        self.center_extent = _check_choice('center_extent', center_extent, CENTER_EXTENTS)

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
                                      vis[sel] if len(vis) else vis, self.grid, self.sigma,
                                      fill_rule=self.fill_rule,
                                      center_extent=self.center_extent)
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
                f'resolution={self.grid.resolution}, groups={self.groups}, sigma={self.sigma}, '
                f'fill_rule={self.fill_rule!r}, center_extent={self.center_extent!r})')
