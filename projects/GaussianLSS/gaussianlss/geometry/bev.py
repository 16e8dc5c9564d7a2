"""Shared geometry of the data layer: the BEV grid, image/BEV augmentation matrices, projection.

Conventions (the project's frames, used by every module):

* **BEV frame** — mmdet3d's LiDAR frame (x right, y forward, z up). The grid covers
  ``[x_min, x_max) x [y_min, y_max)`` at ``resolution`` metres per pixel; BEV pixel
  ``(row r, column c)`` has its centre at ``x = x_min + (c + 0.5) res``,
  ``y = y_min + (r + 0.5) res``. "BEV pixel units" are the continuous coordinates
  ``u = (x - x_min) / res`` (along columns) and ``v = (y - y_min) / res`` (along rows), so the
  centre of pixel ``(r, c)`` is ``(u, v) = (c + 0.5, r + 0.5)``.
* **Image coordinates** — continuous, pixel ``(row i, column j)`` covers ``[j, j+1) x [i, i+1)``
  and has its centre at ``(j + 0.5, i + 0.5)``. nuScenes intrinsics are used as they are.
* **Camera chain** — ``lidar2img = cam2img @ lidar2cam`` (4x4). A point ``X`` (metres) of the
  *augmented* LiDAR frame is projected as::

      P = lidar2img @ inv(lidar_aug_matrix) @ [X, 1]         # (u*d, v*d, d, 1)
      d = P[2];  (u, v) = P[:2] / d                          # perspective divide
      (u', v') = (img_aug_matrix @ [u, v, d, 1])[:2]         # augmented pixel

  ``img_aug_matrix`` has BEVFusion's layout: ``[:2, :2]`` the 2x2 linear part (scale, flip,
  rotation) and ``[:2, 3]`` the translation in pixels, acting on the divided pixel
  ``(u, v, d, 1)``; its depth row is the identity, so depth is unchanged. Use
  :func:`project_points` rather than re-deriving this.
* **lidar_aug_matrix** maps original LiDAR coordinates to augmented ones:
  ``X_aug = lidar_aug_matrix @ X``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = [
    'BEVGrid', 'image_aug_affine', 'affine3_to_aug4', 'project_points', 'bev_aug_matrix',
    'transform_boxes_bev', 'box_bev_corners', 'check_bev_similarity', 'fill_polygons',
    'lidar_depth_map',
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


def image_aug_affine(scale: tuple[float, float], crop: tuple[float, float],
                     flip: bool, rotate_deg: float,
                     out_size: tuple[int, int]) -> np.ndarray:
    """The 3x3 affine map from original to augmented continuous image coordinates.

    Order: resize by ``(sx, sy)``, crop (subtract the crop's top-left corner), horizontal flip
    inside the output (``u -> W_out - u``), rotation by ``rotate_deg`` about the output
    centre (positive = counter-clockwise as displayed, i.e. with y pointing down)::

        A = Rot_c(theta) @ Flip @ T(-crop) @ diag(sx, sy, 1)

    Args:
        scale: ``(sx, sy)`` resize factors (output pixels per input pixel).
        crop: ``(x0, y0)`` top-left corner of the crop in resized-image pixels.
        flip: flip horizontally after cropping.
        rotate_deg: rotation in degrees.
        out_size: ``(H_out, W_out)`` in pixels.

    Returns:
        (3, 3) float64 affine ``A`` with ``[u', v', 1] = A @ [u, v, 1]``.
    """
    h_out, w_out = out_size
    a = np.diag([float(scale[0]), float(scale[1]), 1.0])
    t = np.eye(3)
    t[:2, 2] = [-float(crop[0]), -float(crop[1])]
    a = t @ a
    if flip:
        f = np.array([[-1.0, 0.0, w_out], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        a = f @ a
    if rotate_deg != 0.0:
        th = math.radians(rotate_deg)
        c, s = math.cos(th), math.sin(th)
        # Visually counter-clockwise with y down: the point right of the centre moves up.
        r = np.array([[c, s], [-s, c]])
        centre = np.array([w_out / 2.0, h_out / 2.0])
        rot = np.eye(3)
        rot[:2, :2] = r
        rot[:2, 2] = centre - r @ centre
        a = rot @ a
    return a


def affine3_to_aug4(a: np.ndarray) -> np.ndarray:
    """Embed a 3x3 image affine into BEVFusion's 4x4 ``img_aug_matrix`` layout.

    ``M[:2, :2] = A[:2, :2]``, ``M[:2, 3] = A[:2, 2]``, depth row/column identity, so that
    ``M @ [u, v, d, 1] = [A @ (u, v, 1), d, 1]``.
    """
    m = np.eye(4)
    m[:2, :2] = a[:2, :2]
    m[:2, 3] = a[:2, 2]
    return m


def project_points(points: np.ndarray, lidar2img: np.ndarray,
                   img_aug_matrix: np.ndarray | None = None,
                   lidar_aug_matrix: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Project points of the augmented LiDAR frame onto the augmented image(s).

    Implements the chain of the module docstring.

    Args:
        points: (P, 3) points in metres in the augmented LiDAR frame.
        lidar2img: (4, 4) or (N, 4, 4) ``cam2img @ lidar2cam``.
        img_aug_matrix: (4, 4) or (N, 4, 4) image augmentation, identity if None.
        lidar_aug_matrix: (4, 4) BEV augmentation, identity if None.

    Returns:
        ``uv`` (..., P, 2) augmented pixel coordinates (continuous, pixel centre at +0.5) and
        ``depth`` (..., P) camera depth in metres (negative: behind the camera); the leading
        dimension N is present iff ``lidar2img`` is batched.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    l2i = np.asarray(lidar2img, dtype=np.float64)
    aug = np.eye(4) if img_aug_matrix is None else np.asarray(img_aug_matrix, np.float64)
    laug = np.eye(4) if lidar_aug_matrix is None else np.asarray(lidar_aug_matrix, np.float64)
    hom = np.concatenate([pts, np.ones((len(pts), 1))], axis=1)  # (P, 4)
    orig = hom @ np.linalg.inv(laug).T
    proj = orig @ np.swapaxes(l2i, -1, -2)  # (..., P, 4)
    depth = proj[..., 2]
    safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
    pix = np.stack([proj[..., 0] / safe, proj[..., 1] / safe, depth,
                    np.ones_like(depth)], axis=-1)
    out = pix @ np.swapaxes(aug, -1, -2)
    return out[..., :2], depth


def lidar_depth_map(points: np.ndarray, lidar2img: np.ndarray, img_aug_matrix: np.ndarray,
                    lidar_aug_matrix: np.ndarray | None, feature_size: Sequence[int],
                    stride: Sequence[float], min_depth: float = 1e-3) -> np.ndarray:
    """Nearest LiDAR depth per feature pixel of every view (BEVDepth's depth target).

    Each point is projected onto every augmented image (:func:`project_points`); a point in
    front of a camera and inside its ``(fH s_y, fW s_x)`` input falls into feature pixel
    ``(floor(v / s_y), floor(u / s_x))``, which keeps the smallest depth of its points (the
    surface the pixel sees, not what lies behind it).

    Args:
        points: (P, 3+) metres in the *augmented* LiDAR frame (columns beyond 3 ignored).
        lidar2img: (N, 4, 4) ``cam2img @ lidar2cam``. img_aug_matrix: (N, 4, 4).
        lidar_aug_matrix: (4, 4) BEV augmentation the points went through, or None.
        feature_size: ``(fH, fW)``. stride: ``(s_y, s_x)`` image pixels per feature pixel.
        min_depth: smallest camera depth kept, metres.

    Returns:
        (N, fH, fW) float32 metres, 0 where no point falls.
    """
    l2i = np.asarray(lidar2img, np.float64)
    aug = np.asarray(img_aug_matrix, np.float64)
    if l2i.ndim != 3 or l2i.shape[1:] != (4, 4) or aug.shape != l2i.shape:
        raise ValueError(f'lidar2img and img_aug_matrix must be (N, 4, 4), got {l2i.shape} and '
                         f'{aug.shape}')
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f'points must be (P, 3+), got {pts.shape}')
    f_h, f_w = int(feature_size[0]), int(feature_size[1])
    s_y, s_x = float(stride[0]), float(stride[1])
    uv, depth = project_points(pts[:, :3], l2i, aug, lidar_aug_matrix)  # (N, P, 2), (N, P)
    keep = (depth > min_depth) & (uv[..., 0] >= 0) & (uv[..., 0] < f_w * s_x) & \
        (uv[..., 1] >= 0) & (uv[..., 1] < f_h * s_y)
    view, idx = np.nonzero(keep)
    col = (uv[view, idx, 0] / s_x).astype(np.int64)
    row = (uv[view, idx, 1] / s_y).astype(np.int64)
    out = np.full(len(l2i) * f_h * f_w, np.inf)
    np.minimum.at(out, (view * f_h + row) * f_w + col, depth[view, idx])
    out[np.isinf(out)] = 0.0
    return out.reshape(len(l2i), f_h, f_w).astype(np.float32)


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
