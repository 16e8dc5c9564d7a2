"""The BEV frame and its augmentation: the grid, the BEV augmentation matrix, boxes under it,
footprints and the exact polygon fill (numpy, one sample), and the continuous BEV pixel
coordinates of metric points (torch, what the view transformers splat at).

Frames and conventions: the package docstring (:mod:`projects.GaussianLSS.gaussianlss.geometry`).
The two pixel conventions agree: :class:`BEVGrid` counts ``resolution`` metres per pixel, the
torch functions a ``(H, W)`` grid over ``bev_range`` (``W`` columns along x, ``H`` rows along
y), so a metric point ``(x, y)`` has the continuous pixel coordinates
``(u, v) = ((x - x_min) W / (x_max - x_min), (y - y_min) H / (y_max - y_min))``; pixel
``(r, c)`` covers ``[c, c+1) x [r, r+1)``, its centre is ``(c + 0.5, r + 0.5)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    'BEVGrid', 'bev_aug_matrix', 'check_bev_similarity', 'transform_boxes_bev',
    'box_bev_corners', 'fill_polygons', 'bev_pixels_per_metre', 'metric_to_bev_pixels',
    'bev_pixel_centers',
]


@dataclass(frozen=True)
class BEVGrid:
    """A metric BEV grid in the LiDAR frame.

    Args:
        bev_range: ``(x_min, y_min, x_max, y_max)`` in metres.
        resolution: metres per pixel.
    """

    bev_range: tuple[float, float, float, float] = (-50.0, -50.0, 50.0, 50.0)
    resolution: float = 0.5

    def __post_init__(self) -> None:
        if len(self.bev_range) != 4:
            raise ValueError(
                f'bev_range must be (x_min, y_min, x_max, y_max), got {self.bev_range!r}')
        object.__setattr__(self, 'bev_range', tuple(float(v) for v in self.bev_range))
        object.__setattr__(self, 'resolution', float(self.resolution))
        x_min, y_min, x_max, y_max = self.bev_range
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f'bev_range needs x_max > x_min and y_max > y_min, '
                             f'got {self.bev_range!r}')
        if self.resolution <= 0:
            raise ValueError(f'resolution must be > 0 metres, got {self.resolution}')
        for name, extent in (('x', x_max - x_min), ('y', y_max - y_min)):
            n = extent / self.resolution
            if abs(n - round(n)) > 1e-6:
                raise ValueError(f'the {name} extent {extent} m of bev_range is not a multiple '
                                 f'of resolution {self.resolution} m')

    @property
    def x_min(self) -> float:
        return self.bev_range[0]

    @property
    def y_min(self) -> float:
        return self.bev_range[1]

    @property
    def width(self) -> int:
        """Number of columns (along x)."""
        return int(round((self.bev_range[2] - self.bev_range[0]) / self.resolution))

    @property
    def height(self) -> int:
        """Number of rows (along y)."""
        return int(round((self.bev_range[3] - self.bev_range[1]) / self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` = (rows along y, columns along x)."""
        return self.height, self.width

    def metric_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Metric LiDAR ``(x, y)`` (..., 2) in metres -> continuous BEV pixel ``(u, v)``."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] - self.x_min) / self.resolution,
                         (xy[..., 1] - self.y_min) / self.resolution], axis=-1)

    def pixel_to_metric(self, uv: np.ndarray) -> np.ndarray:
        """Continuous BEV pixel ``(u, v)`` (..., 2) -> metric ``(x, y)`` in metres."""
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([self.x_min + uv[..., 0] * self.resolution,
                         self.y_min + uv[..., 1] * self.resolution], axis=-1)

    def pixel_centers(self) -> np.ndarray:
        """Metric centres of all pixels, (H, W, 2) ``(x, y)`` in metres, ``[r, c]`` indexing."""
        cols = np.arange(self.width) + 0.5
        rows = np.arange(self.height) + 0.5
        uu, vv = np.meshgrid(cols, rows)
        return self.pixel_to_metric(np.stack([uu, vv], axis=-1))

    def metric_to_cv2(self, xy: np.ndarray, shift: int = 0) -> np.ndarray:
        """Metric ``(x, y)`` -> OpenCV drawing coordinates (integer = pixel centre).

        OpenCV puts pixel centres on integers, our continuous pixel centres are at +0.5, hence
        the -0.5. With ``shift`` > 0 the result is fixed point (``round(value * 2**shift)``,
        int32) for cv2's sub-pixel drawing.
        """
        uv = self.metric_to_pixel(xy) - 0.5
        if shift <= 0:
            return uv
        return np.round(uv * (1 << shift)).astype(np.int32)


def bev_aug_matrix(rotation: float = 0.0, scale: float = 1.0,
                   translation: Sequence[float] = (0.0, 0.0, 0.0),
                   flip_x: bool = False, flip_y: bool = False) -> np.ndarray:
    """The 4x4 ``lidar_aug_matrix`` ``X_aug = F @ (s * R_z(rotation) @ X + t)``.

    Args:
        rotation: yaw in radians, counter-clockwise about +z (x towards y).
        scale: uniform scale factor.
        translation: (3,) metres, added after rotation and scaling.
        flip_x: negate x (mirror about the y axis; mmdet3d's 'vertical' flip).
        flip_y: negate y (mirror about the x axis; mmdet3d's 'horizontal' flip).

    Returns:
        (4, 4) float64 matrix.
    """
    c, s = math.cos(rotation), math.sin(rotation)
    m = np.eye(4)
    m[:3, :3] = scale * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m[:3, 3] = np.asarray(translation, dtype=np.float64)
    f = np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0, 1.0])
    return f @ m


def check_bev_similarity(m: np.ndarray) -> float:
    """Check that ``m`` is a BEV similarity (z-axis rotation/flip, uniform scale, translation).

    Returns:
        The scale factor ``s``.

    Raises:
        ValueError: if ``m`` mixes z with x/y or is not a uniform-scale similarity in x/y.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f'lidar_aug_matrix must be 4x4, got shape {m.shape}')
    lin = m[:2, :2]
    s = math.sqrt(abs(np.linalg.det(lin)))
    if (s <= 0 or np.abs(m[2, :2]).max() > 1e-9 or np.abs(m[:2, 2]).max() > 1e-9
            or not np.allclose(lin.T @ lin, s * s * np.eye(2), atol=1e-9)
            or abs(m[2, 2] - s) > 1e-9 or not np.allclose(m[3], [0, 0, 0, 1])):
        raise ValueError('lidar_aug_matrix must be a BEV similarity (rotation about z, flips '
                         f'of x/y, uniform scale, translation), got\n{m}')
    return s


def transform_boxes_bev(boxes: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Apply a BEV similarity to boxes ``(x, y, z, l, w, h, yaw[, vx, vy])``.

    The box centre (whatever its z origin) maps through ``m``; sizes scale by ``s``; the heading
    ``(cos yaw, sin yaw)`` maps through the 2x2 linear part; velocities through the linear part
    (so they scale too, as mmdet3d's ``scale`` does).

    Args:
        boxes: (N, 7) or (N, 9) in metres / radians / metres per second.
        m: (4, 4) similarity, see :func:`check_bev_similarity`.

    Returns:
        (N, 7 or 9) float64 transformed boxes, yaw wrapped to ``[-pi, pi)``.
    """
    s = check_bev_similarity(m)
    b = np.array(boxes, dtype=np.float64).reshape(-1, np.shape(boxes)[-1] if len(boxes) else 7)
    out = b.copy()
    if len(b) == 0:
        return out
    out[:, :3] = b[:, :3] @ m[:3, :3].T + m[:3, 3]
    out[:, 3:6] = b[:, 3:6] * s
    lin = m[:2, :2]
    heading = np.stack([np.cos(b[:, 6]), np.sin(b[:, 6])], axis=1) @ lin.T
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    out[:, 6] = (yaw + np.pi) % (2 * np.pi) - np.pi
    if b.shape[1] >= 9:
        out[:, 7:9] = b[:, 7:9] @ lin.T
    return out


def box_bev_corners(boxes: np.ndarray) -> np.ndarray:
    """BEV footprint corners of boxes ``(x, y, z, l, w, h, yaw, ...)``.

    ``l`` lies along the heading ``yaw`` (mmdet3d LiDAR boxes).

    Args:
        boxes: (N, >=7) metres / radians.

    Returns:
        (N, 4, 2) corners ``(x, y)`` in metres, counter-clockwise starting front-left.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, np.shape(boxes)[-1] if len(boxes) else 7)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    half_l, half_w = b[:, 3] / 2, b[:, 4] / 2
    local = np.stack([np.stack([half_l, half_w], -1), np.stack([-half_l, half_w], -1),
                      np.stack([-half_l, -half_w], -1), np.stack([half_l, -half_w], -1)], axis=1)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (N, 2, 2)
    return np.einsum('nij,nkj->nki', rot, local) + b[:, None, :2]


def fill_polygons(shape: tuple[int, int], rings: Sequence[np.ndarray],
                  window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Exact even-odd polygon fill: a pixel is set iff its centre lies inside.

    cv2's ``fillPoly`` rounds edge positions to the nearest pixel (it also sets pixels up to
    half a pixel outside the polygon), which would make targets and map layers depend on the
    rasteriser rather than on the geometry; this fill has no such bias. All rings (exterior and
    holes, of one or several polygons) are combined with the even-odd rule, so holes are cut.
    A centre exactly on a left/bottom edge counts as inside, on a right/top edge as outside.

    Args:
        shape: ``(H, W)`` of the raster.
        rings: closed or open rings, each (K, 2) continuous pixel coordinates ``(u, v)``
            (pixel ``(r, c)`` has its centre at ``(c + 0.5, r + 0.5)``).
        window: optional ``(r0, r1, c0, c1)`` sub-raster to fill (half-open); the result then
            has shape ``(r1 - r0, c1 - c0)`` and covers those rows/columns.

    Returns:
        (H, W) (or window-sized) bool mask.
    """
    h, w = shape
    r0, r1, c0, c1 = (0, h, 0, w) if window is None else window
    out_h, out_w = max(r1 - r0, 0), max(c1 - c0, 0)
    toggles = np.zeros((out_h, out_w + 1), np.int32)
    if out_h == 0 or out_w == 0:
        return np.zeros((out_h, out_w), bool)
    v = np.arange(r0, r1) + 0.5  # row centres
    for ring in rings:
        p = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
        if len(p) < 3:
            continue
        a, b = p, np.roll(p, -1, axis=0)  # edges a -> b (closing edge included)
        lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
        # crossing of row centre v with edge k: lo <= v < hi (horizontal edges never cross)
        cross = (v[:, None] >= lo[None]) & (v[:, None] < hi[None])
        rows, edges = np.nonzero(cross)
        if len(rows) == 0:
            continue
        ea, eb = a[edges], b[edges]
        t = (v[rows] - ea[:, 1]) / (eb[:, 1] - ea[:, 1])
        x = ea[:, 0] + t * (eb[:, 0] - ea[:, 0])
        # the first column whose centre is >= x toggles the parity
        col = np.clip(np.ceil(x - 0.5).astype(np.int64) - c0, 0, out_w)
        np.add.at(toggles, (rows, col), 1)
    return (np.cumsum(toggles, axis=1)[:, :out_w] % 2).astype(bool)


def bev_pixels_per_metre(bev_range: Sequence[float], grid_size: Sequence[int]
                         ) -> tuple[float, float]:
    """``(S_x, S_y)`` BEV pixels per metre of a ``(H, W)`` grid over ``bev_range``.

    Args:
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres.
        grid_size: ``(H, W)`` rows (along y) and columns (along x).
    """
    x_min, y_min, x_max, y_max = (float(v) for v in bev_range)
    h, w = int(grid_size[0]), int(grid_size[1])
    return w / (x_max - x_min), h / (y_max - y_min)


def metric_to_bev_pixels(xy: Tensor, bev_range: Sequence[float],
                         grid_size: Sequence[int]) -> Tensor:
    """Metric ``(x, y)`` -> continuous BEV pixel ``(u, v)`` (u = column, v = row).

    Args:
        xy (Tensor[..., 2]): metres in the augmented LiDAR frame.
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres.
        grid_size: ``(H, W)``.

    Returns:
        Tensor[..., 2]: ``((x - x_min) S_x, (y - y_min) S_y)``; pixel ``(r, c)`` has its centre
        at ``(c + 0.5, r + 0.5)``.
    """
    sx, sy = bev_pixels_per_metre(bev_range, grid_size)
    return torch.stack([(xy[..., 0] - float(bev_range[0])) * sx,
                        (xy[..., 1] - float(bev_range[1])) * sy], dim=-1)


def bev_pixel_centers(bev_range: Sequence[float], resolution: float, shape: Sequence[int],
                      device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
    """Metric coordinates of the pixel centres of an ``(H, W)`` BEV map (torch, float64).

    The torch counterpart of :meth:`BEVGrid.pixel_centers` for a map of a given shape.

    Args:
        bev_range: ``(x_min, y_min, ...)`` metres (only the minima are read).
        resolution: metres per pixel.
        shape: ``(H, W)`` rows (along y) and columns (along x).

    Returns:
        ``xs`` (Tensor[W]) ``x_min + (c + 0.5) res`` of the columns and ``ys`` (Tensor[H])
        ``y_min + (r + 0.5) res`` of the rows, metres.
    """
    x_min, y_min = float(bev_range[0]), float(bev_range[1])
    h, w = int(shape[0]), int(shape[1])
    ys = y_min + (torch.arange(h, device=device, dtype=torch.float64) + 0.5) * float(resolution)
    xs = x_min + (torch.arange(w, device=device, dtype=torch.float64) + 0.5) * float(resolution)
    return xs, ys
