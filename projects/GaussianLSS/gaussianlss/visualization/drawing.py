r"""Pictures of camera images, BEV maps, Gaussians and boxes (numpy + OpenCV, BGR uint8).

Display convention: a BEV map is stored with rows along +y (forward) and columns along +x
(right) (:mod:`..geometry`); pictures flip the rows so that forward is up. A point of
BEV pixel units ``(u, v)`` (``u`` along columns, ``v`` along rows) of an ``(H, W)`` grid is
drawn at the display point ``(u s, (H - v) s)`` for a display scale ``s``; flipping the rows
negates the covariance term ``\sigma_{uv}``.

Nothing here needs a registry or a model: the functions take arrays, so ``tools/misc/visualize.py``,
``tools/misc/browse_dataset.py`` and ``tools/quickstart.py`` draw the same panels.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

__all__ = [
    'denormalize_images', 'tile_images', 'tint_low_opacity', 'bev_panel', 'heat_panel',
    'gaussian_ellipse_panel', 'draw_bev_boxes', 'draw_projected_boxes', 'titled',
    'hstack_panels', 'vstack_panels', 'box_edges', 'GROUP_COLORS', 'group_color',
    'calibration_panel',
]

# BGR colours of BEV target groups and map layers (others get a hash colour)
GROUP_COLORS: dict[str, tuple[int, int, int]] = {
    'vehicle': (0, 140, 255), 'pedestrian': (255, 80, 0), 'drivable_area': (120, 120, 120),
    'ped_crossing': (0, 200, 200), 'walkway': (200, 100, 200), 'divider': (0, 220, 0),
}
# the 12 edges of a cuboid with mmdet3d's corner order (x0y0z0, x0y0z1, x0y1z1, x0y1z0, ...)
_BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
              (0, 4), (1, 5), (2, 6), (3, 7))


def group_color(name: str) -> tuple[int, int, int]:
    """BGR colour of a group/layer name (stable across runs for unknown names)."""
    if name in GROUP_COLORS:
        return GROUP_COLORS[name]
    h = sum((i + 1) * ord(ch) for i, ch in enumerate(name))
    return (h * 37 % 200 + 55, h * 91 % 200 + 55, h * 53 % 200 + 55)


def box_edges() -> tuple[tuple[int, int], ...]:
    """The 12 corner-index pairs of a box of ``LiDARInstance3DBoxes.corners``."""
    return _BOX_EDGES


def denormalize_images(imgs: np.ndarray, mean: Sequence[float] | None = None,
                       std: Sequence[float] | None = None, rgb: bool = True) -> list[np.ndarray]:
    """Model inputs back to displayable BGR images.

    Args:
        imgs: (N, 3, H, W) float (normalised: ``x = (pixel - mean) / std``) or uint8 images.
        mean: 3 channel means (pixel units) of the normalisation; None: not normalised.
        std: 3 channel standard deviations; None: not normalised.
        rgb: the channels are RGB (the data preprocessor's ``bgr_to_rgb``); they are turned to
            BGR for OpenCV.

    Returns:
        N arrays (H, W, 3) uint8 BGR.
    """
    arr = np.asarray(imgs, dtype=np.float32)
    if arr.ndim != 4 or arr.shape[1] != 3:
        raise ValueError(f'imgs must be (N, 3, H, W), got {arr.shape}')
    if mean is not None and std is not None:
        arr = arr * np.asarray(std, np.float32).reshape(1, 3, 1, 1) + \
            np.asarray(mean, np.float32).reshape(1, 3, 1, 1)
    out = np.clip(arr, 0, 255).astype(np.uint8).transpose(0, 2, 3, 1)
    if rgb:
        out = out[..., ::-1]
    return [np.ascontiguousarray(o) for o in out]


def tile_images(images: Sequence[np.ndarray], cols: int = 3) -> np.ndarray:
    """Tile equally sized (H, W, 3) images row-major into a grid (missing tiles black)."""
    if not images:
        raise ValueError('tile_images needs at least one image')
    h, w = images[0].shape[:2]
    rows = -(-len(images) // cols)
    canvas = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, im in enumerate(images):
        if im.shape[:2] != (h, w):
            im = cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA)
        r, c = divmod(i, cols)
        canvas[r * h:(r + 1) * h, c * w:(c + 1) * w] = im if im.ndim == 3 else im[..., None]
    return canvas


def tint_low_opacity(image: np.ndarray, opacity: np.ndarray, threshold: float,
                     color: tuple[int, int, int] = (255, 0, 255), alpha: float = 0.55
                     ) -> np.ndarray:
    """Tint the image regions whose feature pixels have opacity below ``threshold``.

    As the paper's qualitative figure: the tinted regions are the feature pixels whose
    Gaussians the opacity threshold drops (they contribute nothing to the BEV).

    Args:
        image: (H, W, 3) uint8 BGR.
        opacity: (fH, fW) opacities in [0, 1] of the image's feature pixels (each covers an
            ``H / fH x W / fW`` block).
        threshold: opacity below which a pixel counts as masked out.
        color: BGR tint.
        alpha: tint strength in [0, 1].

    Returns:
        (H, W, 3) uint8, the tinted copy.
    """
    h, w = image.shape[:2]
    op = np.asarray(opacity, np.float32)
    if op.ndim != 2:
        raise ValueError(f'opacity must be (fH, fW), got {op.shape}')
    mask = cv2.resize((op < threshold).astype(np.uint8), (w, h),
                      interpolation=cv2.INTER_NEAREST).astype(bool)
    out = image.astype(np.float32)
    out[mask] = (1 - alpha) * out[mask] + alpha * np.asarray(color, np.float32)
    return out.astype(np.uint8)


def bev_panel(prob: np.ndarray, gt: np.ndarray | None = None, size: int = 256,
              color: tuple[int, int, int] | None = None) -> np.ndarray:
    """A BEV probability (or binary target) map as a picture, forward up.

    Args:
        prob: (H, W) values in [0, 1], rows along +y.
        gt: optional (H, W) ground truth; its outline is drawn in red.
        size: output side length in pixels (nearest-neighbour scaling).
        color: BGR of value 1 (None: grey levels).

    Returns:
        (size, size * W / H, 3) uint8 BGR.
    """
    p = np.clip(np.asarray(prob, np.float32), 0, 1)
    if p.ndim != 2:
        raise ValueError(f'prob must be (H, W), got {p.shape}')
    rgb = np.asarray(color if color is not None else (255, 255, 255), np.float32)
    img = (p[..., None] * rgb).astype(np.uint8)
    if gt is not None:
        edge = (np.asarray(gt) > 0.5).astype(np.uint8)
        contour = cv2.morphologyEx(edge, cv2.MORPH_GRADIENT, np.ones((2, 2), np.uint8)) > 0
        img[contour] = (0, 0, 255)
    h, w = p.shape
    out_w = max(1, round(size * w / h))
    return cv2.resize(img[::-1].copy(), (out_w, size), interpolation=cv2.INTER_NEAREST)


def heat_panel(values: np.ndarray, vmax: float | None = None,
               colormap: int = cv2.COLORMAP_INFERNO) -> tuple[np.ndarray, float]:
    """A non-negative map as a colour-mapped picture (0 dark, ``vmax`` bright).

    Args:
        values: (H, W) non-negative values (e.g. depth standard deviation in metres).
        vmax: value of the brightest colour (None: the 99th percentile).
        colormap: an OpenCV colormap.

    Returns:
        (H, W, 3) uint8 BGR and the ``vmax`` used.
    """
    v = np.nan_to_num(np.asarray(values, np.float32), nan=0.0, posinf=0.0)
    if vmax is None:
        vmax = float(np.percentile(v, 99)) if v.size else 1.0
    vmax = max(float(vmax), 1e-6)
    img = (np.clip(v / vmax, 0, 1) * 255).astype(np.uint8)
    return cv2.applyColorMap(img, colormap), vmax


def _ellipse_axes(covs: np.ndarray, nsigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes (K, 2) and angle (K,) degrees of ``nsigma`` ellipses of (K, 3) covariances."""
    sxx, sxy, syy = covs[:, 0], covs[:, 1], covs[:, 2]
    tr, det = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 0)
    angle = 0.5 * np.degrees(np.arctan2(2 * sxy, sxx - syy))
    return nsigma * np.sqrt(np.stack([l1, l2], 1)), angle


def gaussian_ellipse_panel(base: np.ndarray, grid_shape: tuple[int, int], means: np.ndarray,
                           covs: np.ndarray, opacity: np.ndarray | None = None,
                           max_num: int = 400, nsigma: float = 1.0,
                           color: tuple[int, int, int] = (0, 255, 0)) -> np.ndarray:
    r"""Draw splatted BEV Gaussians as ellipses on a BEV picture.

    Of the Gaussians centred on the grid, the ``max_num`` most opaque are drawn as their
    ``nsigma`` ellipses
    ``(x - \mu)^T \Sigma^{-1} (x - \mu) = n_\sigma^2``, with line brightness following the
    opacity.

    Args:
        base: (S, S', 3) uint8 BEV picture of the ``grid_shape`` grid (forward up).
        grid_shape: ``(H, W)`` of the grid the means/covariances are in.
        means: (K, 2) BEV pixel units ``(u, v)`` (the splatting op's layout).
        covs: (K, 3) ``(s_uu, s_uv, s_vv)`` px².
        opacity: (K,) in [0, 1], or None.
        max_num: most ellipses drawn.
        nsigma: ellipse radius in standard deviations.
        color: BGR of an opaque Gaussian.

    Returns:
        The picture with the ellipses (a copy).
    """
    out = base.copy()
    means = np.asarray(means, np.float64).reshape(-1, 2)
    covs = np.asarray(covs, np.float64).reshape(-1, 3)
    if len(means) != len(covs):
        raise ValueError(f'means {means.shape} and covs {covs.shape} must have the same K')
    op = np.ones(len(means)) if opacity is None else np.asarray(opacity, np.float64).ravel()
    h, w = grid_shape
    # only Gaussians centred on the grid (far-away ones pile up on its border)
    ok = np.isfinite(means).all(1) & np.isfinite(covs).all(1) & np.isfinite(op)
    ok &= (means[:, 0] >= 0) & (means[:, 0] < w) & (means[:, 1] >= 0) & (means[:, 1] < h)
    order = np.flatnonzero(ok)[np.argsort(-op[ok], kind='stable')][:max_num]
    sy, sx = out.shape[0] / h, out.shape[1] / w
    axes, angle = _ellipse_axes(covs[order], nsigma)
    for k, i in enumerate(order):
        # display: x' = u sx, y' = (H - v) sy; flipping y negates the angle
        cx, cy = means[i, 0] * sx, (h - means[i, 1]) * sy
        ax = (max(1, int(round(axes[k, 0] * sx))), max(1, int(round(axes[k, 1] * sy))))
        a = float(op[i])
        col = tuple(int(round(c * (0.35 + 0.65 * a))) for c in color)
        cv2.ellipse(out, (int(round(cx)), int(round(cy))), ax, -float(angle[k]), 0, 360, col,
                    1, cv2.LINE_AA)
    return out


def draw_bev_boxes(base: np.ndarray, corners_xy: np.ndarray, bev_range: Sequence[float],
                   colors: Sequence[tuple[int, int, int]] | tuple[int, int, int] = (0, 255, 0),
                   thickness: int = 1) -> np.ndarray:
    """Draw box footprints (metres) on a BEV picture of ``bev_range`` (forward up).

    Args:
        base: (S, S', 3) uint8 picture covering ``bev_range``.
        corners_xy: (M, 4, 2) footprint corners in metres (``geometry.box_bev_corners``).
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres.
        colors: one BGR colour, or M of them.
        thickness: line width in pixels.

    Returns:
        A copy with the outlines; a short line marks each box's front edge centre.
    """
    out = base.copy()
    x_min, y_min, x_max, y_max = (float(v) for v in bev_range)
    sx, sy = out.shape[1] / (x_max - x_min), out.shape[0] / (y_max - y_min)
    corners = np.asarray(corners_xy, np.float64).reshape(-1, 4, 2)
    for i, c in enumerate(corners):
        col = colors if isinstance(colors, tuple) else colors[i]
        pts = np.stack([(c[:, 0] - x_min) * sx, (y_max - c[:, 1]) * sy], 1)
        cv2.polylines(out, [np.round(pts).astype(np.int32)], True, col, thickness, cv2.LINE_AA)
        front = np.round((pts[0] + pts[3]) / 2).astype(int)
        centre = np.round(pts.mean(0)).astype(int)
        cv2.line(out, tuple(int(v) for v in centre), tuple(int(v) for v in front), col,
                 thickness, cv2.LINE_AA)
    return out


def draw_projected_boxes(image: np.ndarray, corners_uv: np.ndarray, depths: np.ndarray,
                         colors: Sequence[tuple[int, int, int]] | tuple[int, int, int]
                         = (0, 255, 0), min_depth: float = 0.5) -> np.ndarray:
    """Draw projected 3D box wireframes on one camera image.

    Edges with an end behind ``min_depth`` are skipped (no clipping against the image plane:
    a box partly behind the camera shows its visible edges only).

    Args:
        image: (H, W, 3) uint8 BGR.
        corners_uv: (M, 8, 2) corner pixels of the image (:func:`..geometry.project_points_np`).
        depths: (M, 8) camera depths in metres.
        colors: one BGR colour, or M of them.
        min_depth: metres.

    Returns:
        A copy with the wireframes.
    """
    out = image.copy()
    uv = np.asarray(corners_uv, np.float64).reshape(-1, 8, 2)
    d = np.asarray(depths, np.float64).reshape(-1, 8)
    h, w = out.shape[:2]
    for i in range(len(uv)):
        if not (d[i] > min_depth).any():
            continue
        inside = ((uv[i, :, 0] > -w) & (uv[i, :, 0] < 2 * w) & (uv[i, :, 1] > -h) &
                  (uv[i, :, 1] < 2 * h))
        col = colors if isinstance(colors, tuple) else colors[i]
        for a, b in _BOX_EDGES:
            if d[i, a] > min_depth and d[i, b] > min_depth and inside[a] and inside[b]:
                pa = tuple(int(round(v)) for v in uv[i, a])
                pb = tuple(int(round(v)) for v in uv[i, b])
                cv2.line(out, pa, pb, col, 1, cv2.LINE_AA)
    return out


def titled(panel: np.ndarray, title: str, bar: int = 20) -> np.ndarray:
    """The panel with a black title bar on top."""
    out = np.zeros((panel.shape[0] + bar, panel.shape[1], 3), np.uint8)
    out[bar:] = panel
    cv2.putText(out, title, (4, bar - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 255, 255), 1,
                cv2.LINE_AA)
    return out


def hstack_panels(panels: Sequence[np.ndarray], gap: int = 4) -> np.ndarray:
    """Panels side by side, top-aligned, ``gap`` pixels apart (black padding)."""
    h = max(p.shape[0] for p in panels)
    cols = []
    for i, p in enumerate(panels):
        pad = np.zeros((h, p.shape[1] + (gap if i < len(panels) - 1 else 0), 3), np.uint8)
        pad[:p.shape[0], :p.shape[1]] = p
        cols.append(pad)
    return np.concatenate(cols, 1)


def vstack_panels(panels: Sequence[np.ndarray], gap: int = 4) -> np.ndarray:
    """Panels one above the other, left-aligned, ``gap`` pixels apart."""
    w = max(p.shape[1] for p in panels)
    rows = []
    for i, p in enumerate(panels):
        pad = np.zeros((p.shape[0] + (gap if i < len(panels) - 1 else 0), w, 3), np.uint8)
        pad[:p.shape[0], :p.shape[1]] = p
        rows.append(pad)
    return np.concatenate(rows, 0)


def calibration_panel(expected: Sequence[float], observed: Sequence[float],
                      size: int = 200) -> np.ndarray:
    """A calibration curve as a small square plot: observed against expected coverage, both
    in [0, 1] (``gaussianlss_tools/depth_uncertainty.py``'s ``calibration_curve``).

    Grey diagonal: a calibrated Gaussian; the orange curve below it means over-confident
    (too few LiDAR depths inside mean +- k sigma), above it under-confident. Grid lines at
    quarters.

    Returns:
        (size, size, 3) uint8 BGR.
    """
    if len(expected) != len(observed) or len(expected) < 2:
        raise ValueError(f'calibration_panel needs two equally long curves of >= 2 points, got '
                         f'{len(expected)} and {len(observed)}')
    img = np.zeros((size, size, 3), np.uint8)
    left, bottom, pad = 26, 22, 8  # room for the tick labels
    span = size - left - pad

    def pt(x: float, y: float) -> tuple[int, int]:
        x, y = min(max(float(x), 0.0), 1.0), min(max(float(y), 0.0), 1.0)
        return int(round(left + x * span)), int(round(size - bottom - y * (size - bottom - pad)))

    for g in (0.25, 0.5, 0.75):
        cv2.line(img, pt(g, 0), pt(g, 1), (45, 45, 45), 1)
        cv2.line(img, pt(0, g), pt(1, g), (45, 45, 45), 1)
    cv2.rectangle(img, pt(0, 1), pt(1, 0), (110, 110, 110), 1)
    cv2.line(img, pt(0, 0), pt(1, 1), (170, 170, 170), 1, cv2.LINE_AA)
    curve = np.array([pt(x, y) for x, y in zip(expected, observed)], np.int32)
    cv2.polylines(img, [curve], False, (0, 140, 255), 2, cv2.LINE_AA)
    font, scale, col = cv2.FONT_HERSHEY_SIMPLEX, 0.33, (200, 200, 200)
    for v in (0, 1):
        cv2.putText(img, str(v), (pt(v, 0)[0] - 3, size - bottom + 12), font, scale, col, 1,
                    cv2.LINE_AA)
        cv2.putText(img, str(v), (left - 10, pt(0, v)[1] + 4), font, scale, col, 1, cv2.LINE_AA)
    cv2.putText(img, 'expected (Gaussian)', (left + 8, size - 3), font, scale, col, 1,
                cv2.LINE_AA)
    cv2.putText(img, 'observed', (left + 4, pad + 10), font, scale, (0, 140, 255), 1,
                cv2.LINE_AA)
    return img
