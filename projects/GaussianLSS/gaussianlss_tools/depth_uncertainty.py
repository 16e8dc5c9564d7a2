r"""Depth uncertainty against LiDAR: is the predicted depth distribution right, and is its
spread an honest uncertainty?

Three parts, used by ``tools/analysis_tools/depth_uncertainty.py`` and ``tools/quickstart.py``:

1. **LiDAR depth per feature pixel** (:func:`load_lidar_points`, :func:`lidar_feature_depths`).
   The points of a sample (LIDAR_TOP frame, mmdet3d's ``LoadPointsFromFile`` format) go
   through ``lidar2img`` and the image augmentation (``geometry.project_points_np``, the
   chain the view transformers invert). The BEV augmentation does not enter: it moves the BEV
   frame, not the cameras, so camera depths and pixels do not depend on it. A point is kept
   when it is in front of the camera (depth > ``min_depth``) and inside the network input
   image; it falls into feature pixel ``(floor(v / s_y), floor(u / s_x))`` (the pixel of
   ``geometry.feature_pixel_centers``, stride ``s`` = image size / feature size). Per
   feature pixel the target is the **median** of its points' depths (robust to the few points
   of a second surface in the same pixel); their standard deviation is the **spread** reported
   beside the metrics (how much the target itself is ambiguous at this resolution).
2. **The prediction at that pixel**: the categorical distribution ``p`` over the ``D`` bins of
   width ``w`` (centres ``d_i``), its mean ``\mu = \sum_i p_i d_i`` and a variance
   ``\sigma^2``: GaussianLSS's ``aux.depth_var`` (the variance it splatted), for LSS
   the distribution's own ``\sum_i p_i (d_i - \mu)^2`` (``geometry.depth_moments_np``).
3. **Metrics** (pure numpy, :func:`depth_uncertainty_metrics`), optionally weighted per pixel
   (``weights``: GaussianLSS's opacity, where the model says a pixel matters), for the target
   depths ``t`` inside the bins' range ``[d_min, d_max]`` (outside it the categorical density
   is zero; those pixels are counted, not scored):

   * ``abs_rel = E[|\mu - t| / t]``, ``rmse = sqrt(E[(\mu - t)^2])`` (metres).
   * ``nll_categorical = E[-log(p_k / w)]``: the distribution read as a piecewise-constant
     density, ``k`` the bin containing ``t`` (bin ``i`` covers
     ``[d_min + i w, d_min + (i + 1) w)``, ``t = d_max`` in the last); ``p_k`` is floored at
     ``1e-12`` so a hand-built one-hot distribution gives a finite (large) value.
   * ``nll_gaussian = E[0.5 log(2 \pi \sigma^2) + (t - \mu)^2 / (2 \sigma^2)]`` with
     ``\sigma^2`` floored at ``1e-6`` m² (a one-hot distribution has zero variance). Both NLLs
     are in nats per pixel, densities per metre: comparable with each other.
   * ``coverage[k] = P(|t - \mu| <= k \sigma)`` for k = 0.5, 1, 2, 3, against a Gaussian's
     ``erf(k / sqrt 2)`` = 38.3, 68.3, 95.4, 99.7 %: below means over-confident, above
     under-confident. The ``calibration_curve`` is the same on a fine k grid.
   * **Sparsification**: sort the pixels by ``\sigma``, most uncertain first, remove a
     fraction ``f`` of them (of the weight) and compute the AbsRel of the rest; the
     **oracle** removes by the true per-pixel AbsRel instead (the best any order can do).
     ``ause = \int_0^1 (curve - oracle) df`` (trapezoid over ``f`` = 0, 0.02, ..., 0.98;
     AbsRel units, not normalised). 0 is a perfect ranking; ``ause_random`` is the area of an
     uninformative order (a flat curve at the full-set AbsRel), for scale.
   * ``error_vs_sigma``: pixels in 10 quantile bins of ``\sigma``, per bin the RMS of
     ``\sigma`` and of ``t - \mu``; a calibrated Gaussian lies on the diagonal.

   :func:`metrics_by_distance` repeats them per camera-depth bin of ``t`` (default 0-20,
   20-40, 40-60 m); an empty bin has ``n_pixels`` 0 and None metrics.

:func:`collect_lidar_pairs` runs a model over a dataloader and gathers (target, prediction)
per feature pixel; it is the only function here that touches a model.
"""
from __future__ import annotations

import math
import os.path as osp
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

__all__ = [
    'GAUSSIAN_COVERAGE', 'DEFAULT_KS', 'DEFAULT_DISTANCE_BINS', 'LidarPixelDepths',
    'PixelPairs', 'load_lidar_points', 'resolve_lidar_path', 'lidar_feature_depths',
    'bin_index', 'categorical_nll', 'gaussian_nll', 'coverage',
    'gaussian_coverage', 'sparsification', 'error_vs_sigma', 'depth_uncertainty_metrics',
    'metrics_by_distance', 'collect_lidar_pairs', 'evaluate_pairs', 'summary',
]

DEFAULT_KS = (0.5, 1.0, 2.0, 3.0)
DEFAULT_DISTANCE_BINS = (0.0, 20.0, 40.0, 60.0)
PROB_FLOOR = 1e-12
VAR_FLOOR = 1e-6
SPARSIFICATION_FRACTIONS = tuple(np.round(np.arange(0.0, 1.0, 0.02), 2).tolist())
CALIBRATION_KS = tuple(np.round(np.arange(0.0, 3.01, 0.1), 2).tolist())


def gaussian_coverage(k: float) -> float:
    """``P(|X - \\mu| <= k \\sigma)`` of a Gaussian: ``erf(k / sqrt(2))``."""
    return math.erf(float(k) / math.sqrt(2.0))


GAUSSIAN_COVERAGE = {k: gaussian_coverage(k) for k in DEFAULT_KS}


# ----------------------------------------------------------------------------- LiDAR side
def resolve_lidar_path(info: dict, pts_prefix: str | None) -> str:
    """The LiDAR file of a dataset info: ``info['lidar_points']['lidar_path']``, joined with
    the dataset's ``data_prefix['pts']`` unless it is already a path that exists (mmdet3d
    joins it only for LiDAR modality; the camera-only datasets here keep the bare name)."""
    lp = info.get('lidar_points')
    if not isinstance(lp, dict) or not lp.get('lidar_path'):
        raise KeyError(f"the dataset info of sample {info.get('token', '?')} has no "
                       "lidar_points['lidar_path']: the info files must come from "
                       'tools/dataset_converters/create_data.py (mmdet3d v2 format)')
    path = str(lp['lidar_path'])
    if osp.isabs(path) or osp.isfile(path) or not pts_prefix:
        return path
    return osp.join(pts_prefix, path)


def load_lidar_points(path: str, load_dim: int = 5) -> np.ndarray:
    """(P, 3) float64 x, y, z of a LiDAR file in ``LoadPointsFromFile``'s format: float32
    values, ``load_dim`` per point (nuScenes: x, y, z, intensity, ring), or a ``.npy``."""
    if not osp.isfile(path):
        raise FileNotFoundError(f'LiDAR file not found: {path} (the info\'s '
                                "lidar_points['lidar_path'] under data_prefix['pts'])")
    if path.endswith('.npy'):
        pts = np.load(path)
    else:
        pts = np.fromfile(path, dtype=np.float32)
        if pts.size % int(load_dim):
            raise ValueError(f'LiDAR file {path} has {pts.size} float32 values, not a multiple '
                             f'of load_dim={load_dim} (num_pts_feats of the info)')
        pts = pts.reshape(-1, int(load_dim))
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f'LiDAR file {path}: expected (P, >=3) points, got {pts.shape}')
    return np.asarray(pts[:, :3], dtype=np.float64)


@dataclass
class LidarPixelDepths:
    """LiDAR depth per feature pixel that holds points (K pixels).

    Attributes:
        view, row, col (int64[K]): the feature pixel.
        depth (float64[K]): median camera depth of its points, metres.
        spread (float64[K]): standard deviation of those depths, metres (0 for one point).
        count (int64[K]): its points.
        num_points, num_points_kept: points given / in front of a camera and inside its image
            (a point seen by two cameras counts twice).
    """

    view: np.ndarray
    row: np.ndarray
    col: np.ndarray
    depth: np.ndarray
    spread: np.ndarray
    count: np.ndarray
    num_points: int = 0
    num_points_kept: int = 0


def lidar_feature_depths(points: np.ndarray, lidar2img: np.ndarray, img_aug_matrix: np.ndarray,
                         feature_size: Sequence[int], stride: Sequence[float],
                         image_size: Sequence[float] | None = None,
                         min_depth: float = 1e-3) -> LidarPixelDepths:
    """Median LiDAR depth per feature pixel of every view (see the module docstring).

    Args:
        points: (P, 3) metres in the original LiDAR frame.
        lidar2img: (N, 4, 4) ``cam2img @ lidar2cam``. img_aug_matrix: (N, 4, 4).
        feature_size: ``(fH, fW)``. stride: ``(s_y, s_x)`` image pixels per feature pixel.
        image_size: ``(H, W)`` of the network input (default: the feature grid's extent
            ``(fH s_y, fW s_x)``); points outside it are dropped.
        min_depth: smallest camera depth kept, metres (in front of the camera).
    """
    from projects.GaussianLSS.gaussianlss.geometry import project_points_np

    l2i = np.asarray(lidar2img, np.float64)
    aug = np.asarray(img_aug_matrix, np.float64)
    if l2i.ndim != 3 or l2i.shape[1:] != (4, 4) or aug.shape != l2i.shape:
        raise ValueError(f'lidar2img and img_aug_matrix must be (N, 4, 4), got {l2i.shape} and '
                         f'{aug.shape}')
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    f_h, f_w = int(feature_size[0]), int(feature_size[1])
    s_y, s_x = float(stride[0]), float(stride[1])
    h, w = (f_h * s_y, f_w * s_x) if image_size is None else (
        min(float(image_size[0]), f_h * s_y), min(float(image_size[1]), f_w * s_x))
    uv, depth = project_points_np(pts, l2i, aug)  # (N, P, 2), (N, P)
    keep = (depth > min_depth) & (uv[..., 0] >= 0) & (uv[..., 0] < w) & \
        (uv[..., 1] >= 0) & (uv[..., 1] < h)
    view, idx = np.nonzero(keep)
    d = depth[view, idx]
    col = np.minimum((uv[view, idx, 0] / s_x).astype(np.int64), f_w - 1)
    row = np.minimum((uv[view, idx, 1] / s_y).astype(np.int64), f_h - 1)
    key = (view.astype(np.int64) * f_h + row) * f_w + col
    order = np.lexsort((d, key))  # by pixel, then by depth within the pixel
    key, d = key[order], d[order]
    uniq, start, count = np.unique(key, return_index=True, return_counts=True)
    # median of a sorted run: the middle element, or the mean of the two middle ones
    median = 0.5 * (d[start + (count - 1) // 2] + d[start + count // 2])
    mean = np.add.reduceat(d, start) / count if len(d) else np.zeros(0)
    sq = np.add.reduceat(d * d, start) / count if len(d) else np.zeros(0)
    spread = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    return LidarPixelDepths(view=uniq // (f_h * f_w), row=(uniq // f_w) % f_h, col=uniq % f_w,
                            depth=median, spread=spread, count=count.astype(np.int64),
                            num_points=len(pts), num_points_kept=int(keep.sum()))


# ----------------------------------------------------------------------------- metrics
def bin_index(target: np.ndarray, depth_range: Sequence[float], num_bins: int) -> np.ndarray:
    """Bin of each depth: ``floor((t - d_min) / w)``, clipped to ``[0, D - 1]``."""
    d0, d1 = float(depth_range[0]), float(depth_range[1])
    width = (d1 - d0) / int(num_bins)
    return np.clip(np.floor((np.asarray(target, np.float64) - d0) / width), 0,
                   int(num_bins) - 1).astype(np.int64)


def categorical_nll(probs: np.ndarray, target: np.ndarray,
                    depth_range: Sequence[float]) -> np.ndarray:
    """``-log(p_k / w)`` per pixel: the categorical distribution as a piecewise-constant
    density (per metre) at ``t``; ``p_k`` floored at 1e-12."""
    p = np.asarray(probs, np.float64)
    k = bin_index(target, depth_range, p.shape[1])
    width = (float(depth_range[1]) - float(depth_range[0])) / p.shape[1]
    pk = np.maximum(p[np.arange(len(k)), k], PROB_FLOOR)
    return -np.log(pk / width)


def gaussian_nll(target: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """``0.5 log(2 pi sigma^2) + (t - mu)^2 / (2 sigma^2)`` per pixel, ``sigma^2 >= 1e-6``."""
    v = np.maximum(np.asarray(var, np.float64), VAR_FLOOR)
    r = np.asarray(target, np.float64) - np.asarray(mean, np.float64)
    return 0.5 * np.log(2.0 * np.pi * v) + r * r / (2.0 * v)


def _wmean(x: np.ndarray, w: np.ndarray) -> float:
    return float((x * w).sum() / w.sum())


def coverage(target: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
             ks: Sequence[float] = DEFAULT_KS, weights: np.ndarray | None = None
             ) -> dict[float, float]:
    """Fraction (of the weight) of the targets with ``|t - mu| <= k sigma``, per k."""
    t = np.asarray(target, np.float64)
    w = np.ones_like(t) if weights is None else np.asarray(weights, np.float64)
    dev = np.abs(t - np.asarray(mean, np.float64))
    s = np.asarray(sigma, np.float64)
    return {float(k): _wmean((dev <= k * s).astype(np.float64), w) for k in ks}


def _trapezoid(y: np.ndarray, x: np.ndarray) -> float:
    # np.trapz is renamed in numpy 2; the rule itself is one line
    return float(((y[1:] + y[:-1]) * np.diff(x)).sum() / 2.0)


def _removal_curve(error: np.ndarray, order: np.ndarray, w: np.ndarray,
                   fractions: np.ndarray) -> np.ndarray:
    """Weighted mean error left after removing the first ``f`` of the weight in ``order``."""
    e, ws = error[order], w[order]
    # suffix sums: what is left after removing the first m items
    left_we = np.concatenate([np.cumsum((e * ws)[::-1])[::-1], [0.0]])
    left_w = np.concatenate([np.cumsum(ws[::-1])[::-1], [0.0]])
    cum = np.cumsum(ws)
    m = np.searchsorted(cum, fractions * cum[-1] * (1 + 1e-12), side='right')
    m = np.minimum(m, len(e) - 1)  # keep at least one pixel
    return left_we[m] / left_w[m]


def sparsification(error: np.ndarray, uncertainty: np.ndarray,
                   weights: np.ndarray | None = None,
                   fractions: Sequence[float] = SPARSIFICATION_FRACTIONS) -> dict:
    """Sparsification curve of ``error`` when removing the most ``uncertainty`` first, the
    oracle's (removing the largest ``error`` first) and the area between them (AUSE).

    Returns:
        dict ``fractions``, ``curve``, ``oracle`` (lists), ``ause`` and ``ause_random``
        (the area of a flat curve at the full-set error: an uninformative order).
    """
    e = np.asarray(error, np.float64)
    u = np.asarray(uncertainty, np.float64)
    w = np.ones_like(e) if weights is None else np.asarray(weights, np.float64)
    f = np.asarray(fractions, np.float64)
    # stable sorts: ties keep the pixel order, so a constant uncertainty is a fixed order
    curve = _removal_curve(e, np.argsort(-u, kind='stable'), w, f)
    oracle = _removal_curve(e, np.argsort(-e, kind='stable'), w, f)
    full = _wmean(e, w)
    return dict(fractions=f.tolist(), curve=curve.tolist(), oracle=oracle.tolist(),
                ause=_trapezoid(curve - oracle, f), ause_random=_trapezoid(full - oracle, f))


def error_vs_sigma(target: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                   num_bins: int = 10) -> dict:
    """RMS ``sigma`` and RMS ``t - mu`` in ``num_bins`` quantile bins of ``sigma``."""
    t, m, s = (np.asarray(a, np.float64) for a in (target, mean, sigma))
    order = np.argsort(s, kind='stable')
    groups = [g for g in np.array_split(order, min(num_bins, len(order))) if len(g)]
    return dict(sigma_rms=[float(np.sqrt(np.mean(s[g] ** 2))) for g in groups],
                error_rms=[float(np.sqrt(np.mean((t[g] - m[g]) ** 2))) for g in groups],
                count=[int(len(g)) for g in groups])


def depth_uncertainty_metrics(target: np.ndarray, mean: np.ndarray, var: np.ndarray,
                              probs: np.ndarray, depth_range: Sequence[float],
                              weights: np.ndarray | None = None,
                              ks: Sequence[float] = DEFAULT_KS) -> dict:
    """All metrics of the module docstring for K pixels (targets inside ``depth_range``).

    Args:
        target: (K,) LiDAR depths, metres. mean, var: (K,) the predicted Gaussian.
        probs: (K, D) the categorical distributions over equal bins of ``depth_range``.
        weights: (K,) non-negative pixel weights (None: all 1).
    """
    t = np.asarray(target, np.float64)
    n = len(t)
    if n == 0:
        return dict(n_pixels=0, weight_sum=0.0, abs_rel=None, rmse=None, nll_categorical=None,
                    nll_gaussian=None, coverage={float(k): None for k in ks}, sigma_rms=None,
                    ause=None, ause_random=None, sparsification=None, calibration_curve=None,
                    error_vs_sigma=None)
    w = np.ones(n) if weights is None else np.asarray(weights, np.float64)
    if w.shape != (n,) or (w < 0).any() or w.sum() <= 0:
        raise ValueError(f'weights must be {n} non-negative values with a positive sum')
    mu = np.asarray(mean, np.float64)
    v = np.maximum(np.asarray(var, np.float64), 0.0)
    sigma = np.sqrt(v)
    rel = np.abs(mu - t) / t
    sp = sparsification(rel, sigma, w)
    cal = coverage(t, mu, sigma, CALIBRATION_KS, w)
    return dict(
        n_pixels=n, weight_sum=float(w.sum()), abs_rel=_wmean(rel, w),
        rmse=math.sqrt(_wmean((mu - t) ** 2, w)),
        nll_categorical=_wmean(categorical_nll(probs, t, depth_range), w),
        nll_gaussian=_wmean(gaussian_nll(t, mu, v), w),
        coverage=coverage(t, mu, sigma, ks, w), sigma_rms=math.sqrt(_wmean(v, w)),
        ause=sp['ause'], ause_random=sp['ause_random'], sparsification=sp,
        calibration_curve=dict(k=list(cal), observed=list(cal.values()),
                               expected=[gaussian_coverage(k) for k in cal]),
        error_vs_sigma=error_vs_sigma(t, mu, sigma))


def _bin_label(lo: float, hi: float) -> str:
    return f'{lo:g}-{hi:g} m'


def metrics_by_distance(target: np.ndarray, mean: np.ndarray, var: np.ndarray,
                        probs: np.ndarray, depth_range: Sequence[float],
                        weights: np.ndarray | None = None,
                        distance_bins: Sequence[float] = DEFAULT_DISTANCE_BINS,
                        ks: Sequence[float] = DEFAULT_KS) -> dict[str, dict]:
    """``{'all': ..., '0-20 m': ..., ...}``: :func:`depth_uncertainty_metrics` over all
    pixels and per ``[lo, hi)`` bin of the target depth (the last bin includes ``hi``)."""
    edges = [float(e) for e in distance_bins]
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f'distance_bins must be at least 2 increasing edges, got {edges}')
    t = np.asarray(target, np.float64)
    probs = np.asarray(probs, np.float64)
    w = None if weights is None else np.asarray(weights, np.float64)

    def sub(sel):
        return depth_uncertainty_metrics(t[sel], np.asarray(mean)[sel], np.asarray(var)[sel],
                                         probs[sel], depth_range,
                                         None if w is None else w[sel], ks)

    out = {'all': sub(np.ones(len(t), bool))}
    for i, (lo, hi) in enumerate(zip(edges, edges[1:])):
        sel = (t >= lo) & ((t < hi) if i < len(edges) - 2 else (t <= hi))
        # an all-zero weight bin (e.g. opacity 0 everywhere) cannot be averaged
        out[_bin_label(lo, hi)] = sub(sel) if sel.any() and (w is None or w[sel].sum() > 0) \
            else depth_uncertainty_metrics(t[:0], t[:0], t[:0], probs[:0], depth_range, ks=ks)
    return out


# ----------------------------------------------------------------------------- model side
@dataclass
class PixelPairs:
    """Feature pixels with LiDAR points and the prediction there (K pixels, all float64).

    Attributes:
        target, spread, count: LiDAR median depth, spread of the depths (metres), points.
        mean, var: the predicted depth mean and variance (see ``variance_source``).
        probs (K, D): the categorical distributions.
        opacity (K,): GaussianLSS's opacity, None for LSS.
        sample, view, row, col (int64[K]): the sample (index in the evaluated order), camera
            and feature pixel.
        depth_range, bin_centers: the bins.
        variance_source: where ``var`` comes from.
        num_points, num_points_kept: LiDAR points read / projected into a camera's image.
        num_samples: samples evaluated. view_transform: the class name.
        feature_size, stride: the feature grid and its stride (image pixels).
    """

    target: np.ndarray
    spread: np.ndarray
    count: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    probs: np.ndarray
    opacity: np.ndarray | None
    sample: np.ndarray
    view: np.ndarray
    row: np.ndarray
    col: np.ndarray
    depth_range: tuple[float, float]
    bin_centers: np.ndarray
    variance_source: str
    num_points: int = 0
    num_points_kept: int = 0
    num_samples: int = 0
    view_transform: str = ''
    feature_size: tuple[int, int] = (0, 0)
    stride: tuple[float, float] = (0.0, 0.0)

    def in_range(self) -> np.ndarray:
        """Pixels whose target lies inside the bins' ``[d_min, d_max]``."""
        return (self.target >= self.depth_range[0]) & (self.target <= self.depth_range[1])


def _view_transform(model: Any) -> Any:
    from projects.GaussianLSS.gaussianlss.engine import unwrap_model

    model = unwrap_model(model)
    vt = getattr(model, 'view_transform', None)
    if vt is None or not hasattr(vt, 'depth_bins') or not hasattr(model, 'predict_with_aux'):
        raise AttributeError(f'{type(model).__name__} has no predict_with_aux and '
                             'view_transform with depth bins: the depth-uncertainty evaluation '
                             'needs a model of the plugin (GaussianLSSSegmentor, '
                             'GaussianLSSBEVDet) with a GaussianLSS or LSS view transformer '
                             '(GaussianLSSTransform, LSSBaselineTransform)')
    return model, vt


def collect_lidar_pairs(model: Any, data_loader: Any, max_samples: int | None = None,
                        progress: Callable[[str], None] | None = None) -> PixelPairs:
    """Run ``model.predict_with_aux`` over ``data_loader`` (unshuffled) and pair, per feature
    pixel that holds LiDAR points, the target with the view transformer's aux of the batch.

    The LiDAR file of each sample comes from the dataset's info (``get_data_info`` in loader
    order; the sample token is checked against the batch's metainfo).
    """
    import torch

    from projects.GaussianLSS.gaussianlss.geometry import depth_moments_np, resolve_feature_stride
    from projects.GaussianLSS.gaussianlss.structures import CameraInputs

    model, vt = _view_transform(model)
    dataset = data_loader.dataset
    pts_prefix = getattr(dataset, 'data_prefix', {}).get('pts')
    bins = vt.depth_bins.detach().double().cpu().numpy()
    depth_range = tuple(float(v) for v in vt.depth_range)
    width = (depth_range[1] - depth_range[0]) / len(bins)
    if not np.allclose(np.diff(bins), width, rtol=1e-4):
        raise ValueError(f'{type(vt).__name__}.depth_bins are not {len(bins)} equal bins of '
                         f'{depth_range}: the categorical density needs equal widths')
    parts: dict[str, list] = {k: [] for k in ('target', 'spread', 'count', 'mean', 'var',
                                              'probs', 'opacity', 'sample', 'view', 'row',
                                              'col')}
    n_pts = n_kept = 0
    index = 0
    var_source = None
    feature_size, stride = (0, 0), (0.0, 0.0)
    model.eval()
    for data in data_loader:
        if max_samples is not None and index >= max_samples:
            break
        with torch.no_grad():
            data = model.data_preprocessor(data, False)
            samples, aux = model.predict_with_aux(data['inputs'], data['data_samples'])
        if aux is None or getattr(aux, 'depth', None) is None:
            raise AttributeError(f'the aux of {type(vt).__name__} holds no depth distribution '
                                 'after predict_with_aux')
        b, n, d, f_h, f_w = aux.depth.shape
        if d != len(bins):
            raise ValueError(f'aux.depth has {d} bins, depth_bins has {len(bins)}')
        probs = aux.depth.double().cpu().numpy()
        mean = aux.depth_mean.double().cpu().numpy()
        if aux.depth_var is not None:
            var = aux.depth_var.double().cpu().numpy()
            var_source = 'aux.depth_var (the splatted variance)'
        else:
            var = depth_moments_np(np.moveaxis(probs, 2, -1).reshape(-1, d), bins)[1]
            var = var.reshape(b, n, f_h, f_w)
            var_source = 'the distribution (sum p_i (d_i - mean)^2)'
        opac = None if aux.opacity is None else aux.opacity.double().cpu().numpy()
        cameras = CameraInputs.from_metainfo(samples, n, 'cpu')
        image_size = vt.image_size if vt.image_size is not None or \
            vt.feature_stride is not None else cameras.image_size
        stride = resolve_feature_stride((f_h, f_w), image_size, vt.feature_stride)
        feature_size = (f_h, f_w)
        for i in range(b):
            if max_samples is not None and index >= max_samples:
                break
            meta = samples[i].metainfo
            info = dataset.get_data_info(index)
            if meta.get('token') is not None and info.get('token') is not None and \
                    meta['token'] != info['token']:
                raise RuntimeError(f'sample {index}: the batch token {meta["token"]} is not '
                                   f'the dataset\'s {info["token"]}; the loader must not '
                                   'shuffle')
            path = meta.get('lidar_path') or resolve_lidar_path(info, pts_prefix)
            load_dim = int(info.get('lidar_points', {}).get('num_pts_feats', 5))
            pts = load_lidar_points(path, load_dim)
            shape = meta.get('img_shape')
            if shape is not None and len(shape) and isinstance(shape[0], (tuple, list)):
                shape = shape[0]  # one per view, all equal
            lid = lidar_feature_depths(pts, cameras.lidar2img[i].numpy(),
                                       cameras.img_aug[i].numpy(), (f_h, f_w), stride,
                                       None if shape is None else tuple(shape[:2]))
            n_pts += lid.num_points
            n_kept += lid.num_points_kept
            sel = (lid.view, lid.row, lid.col)
            parts['target'].append(lid.depth)
            parts['spread'].append(lid.spread)
            parts['count'].append(lid.count)
            parts['mean'].append(mean[i][sel])
            parts['var'].append(var[i][sel])
            parts['probs'].append(np.moveaxis(probs[i], 1, -1)[sel])  # (K, D)
            if opac is not None:
                parts['opacity'].append(opac[i][sel])
            parts['sample'].append(np.full(len(lid.depth), index))
            parts['view'].append(lid.view)
            parts['row'].append(lid.row)
            parts['col'].append(lid.col)
            index += 1
        if progress is not None:
            progress(f'{index} samples')
    if index == 0:
        raise ValueError('the dataloader gave no samples')
    cat = {k: (np.concatenate(v) if v else None) for k, v in parts.items()}
    if cat['target'] is None or len(cat['target']) == 0:
        raise ValueError(f'no LiDAR point fell into any camera image of the {index} samples: '
                         'check the LiDAR files and the calibration')
    return PixelPairs(target=cat['target'], spread=cat['spread'], count=cat['count'],
                      mean=cat['mean'], var=cat['var'], probs=cat['probs'],
                      opacity=cat['opacity'], sample=cat['sample'], view=cat['view'],
                      row=cat['row'], col=cat['col'], depth_range=depth_range,
                      bin_centers=bins, variance_source=var_source, num_points=n_pts,
                      num_points_kept=n_kept, num_samples=index,
                      view_transform=type(vt).__name__, feature_size=feature_size,
                      stride=tuple(float(s) for s in stride))


def evaluate_pairs(pairs: PixelPairs, opacity_weighted: bool = False,
                   distance_bins: Sequence[float] = DEFAULT_DISTANCE_BINS,
                   ks: Sequence[float] = DEFAULT_KS) -> dict:
    """The metrics (:func:`metrics_by_distance`) of the in-range pixels plus the LiDAR
    statistics; ``opacity_weighted`` weights each pixel by its opacity (GaussianLSS)."""
    if opacity_weighted and pairs.opacity is None:
        raise ValueError(f'--opacity-weighted needs an opacity per pixel; '
                         f'{pairs.view_transform} has none (GaussianLSS only)')
    sel = pairs.in_range()
    w = pairs.opacity[sel] if opacity_weighted else None
    metrics = metrics_by_distance(pairs.target[sel], pairs.mean[sel], pairs.var[sel],
                                  pairs.probs[sel], pairs.depth_range, w, distance_bins, ks) \
        if sel.any() else None
    if metrics is None:
        raise ValueError(f'no LiDAR depth lies in the bins\' range {pairs.depth_range} m')
    return dict(
        view_transform=pairs.view_transform, num_samples=pairs.num_samples,
        depth_range=list(pairs.depth_range), num_bins=len(pairs.bin_centers),
        bin_width=(pairs.depth_range[1] - pairs.depth_range[0]) / len(pairs.bin_centers),
        feature_size=list(pairs.feature_size), stride=list(pairs.stride),
        variance_source=pairs.variance_source, opacity_weighted=bool(opacity_weighted),
        distance_bins=[float(e) for e in distance_bins], ks=[float(k) for k in ks],
        gaussian_coverage={str(k): gaussian_coverage(k) for k in ks},
        lidar=dict(points=pairs.num_points, points_in_images=pairs.num_points_kept,
                   pixels_with_points=int(len(pairs.target)), pixels_in_range=int(sel.sum()),
                   pixels_out_of_range=int((~sel).sum()),
                   points_per_pixel_mean=float(pairs.count.mean()),
                   spread_median_m=float(np.median(pairs.spread)),
                   spread_mean_m=float(pairs.spread.mean())),
        metrics=metrics)


def summary(result: dict) -> dict:
    """The headline numbers of :func:`evaluate_pairs`' result over all pixels: AbsRel,
    coverage at k = 1 (a Gaussian: 0.683) and AUSE, with RMSE, the Gaussian NLL, the pixel
    count and the calibration curve."""
    m = result['metrics']['all']
    return dict(abs_rel=m['abs_rel'], coverage_k1=m['coverage'].get(1.0), ause=m['ause'],
                rmse=m['rmse'], nll_gaussian=m['nll_gaussian'], n_pixels=m['n_pixels'],
                calibration_curve=m['calibration_curve'])
