"""Typed data passed between the stages of the camera-to-BEV models.

* :class:`CameraInputs`: what a view transformer needs besides the image features: the
  camera and augmentation matrices of a batch and the size of the network input. Built once
  per batch, from the data samples' metainfo (:meth:`CameraInputs.from_metainfo`, what the
  models do) or from the tensors of mmdet3d BEVFusion's ``view_transform`` call
  (:meth:`CameraInputs.from_tensors`).
* :class:`ViewTransformResult`: what a view transformer's forward returns, the BEV map and
  a :class:`ViewTransformAux`.
* :class:`ViewTransformAux`: what the forward saw besides the BEV (opacity, depth
  distribution and its moments, retained-Gaussian counts, the depth logits), for the depth
  loss, logging, hooks and figures; :meth:`ViewTransformAux.log_values` gives the scalars
  the models log.

Matrices are float64: the view transformer inverts them (camera geometry in double).
Frames and conventions: :mod:`.geometry` (overview: docs/architecture.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from .geometry import lidar2img_from_intrinsics

__all__ = ['CameraInputs', 'ViewTransformAux', 'ViewTransformResult', 'metainfo_dicts']


def metainfo_dicts(metas: Any) -> list[dict]:
    """A batch's metainfo as a list of dicts (data samples and a single dict accepted)."""
    if isinstance(metas, dict):
        metas = [metas]
    if not isinstance(metas, (list, tuple)) or not metas:
        raise ValueError(f'metas must be a non-empty list of per-sample dicts, got '
                         f'{type(metas).__name__}')
    out = []
    for i, m in enumerate(metas):
        if hasattr(m, 'metainfo'):  # a Det3DDataSample
            m = m.metainfo
        if not isinstance(m, dict):
            raise ValueError(f'metas[{i}] must be a dict (or a data sample with .metainfo), '
                             f'got {type(m).__name__}')
        out.append(m)
    return out


def _as_float64(value: Any, name: str, device: torch.device | str) -> Tensor:
    try:
        return torch.as_tensor(np.asarray(value.detach().cpu() if isinstance(value, Tensor)
                                          else value, dtype=np.float64), device=device)
    except (TypeError, ValueError) as err:
        raise ValueError(f'{name} is not a numeric matrix: {err}') from err


def _input_size(metas: list[dict]) -> tuple[int, int] | None:
    """``(H, W)`` of the network input from ``pad_shape`` (else ``img_shape``), if recorded."""
    for key in ('pad_shape', 'img_shape'):
        if not all(key in m for m in metas):
            continue
        shapes = []
        for i, m in enumerate(metas):
            s = m[key]
            # mmdet3d may store one shape per view; the views share the input size
            if len(s) and isinstance(s[0], (tuple, list, np.ndarray)):
                if len({tuple(int(v) for v in e[:2]) for e in s}) != 1:
                    raise ValueError(f"metas[{i}]['{key}'] has views of different sizes: {s!r}")
                s = s[0]
            if len(s) < 2:
                raise ValueError(f"metas[{i}]['{key}'] must be (H, W[, C]), got {s!r}")
            shapes.append((int(s[0]), int(s[1])))
        if len(set(shapes)) != 1:
            raise ValueError(f"metas' '{key}' differs across the batch: {shapes}")
        return shapes[0]
    return None


@dataclass(frozen=True)
class CameraInputs:
    """Camera and augmentation matrices of B samples of N views.

    Attributes:
        lidar2img (Tensor[B, N, 4, 4]): ``cam2img @ lidar2cam`` of the original LiDAR frame.
        img_aug (Tensor[B, N, 4, 4]): image augmentation, BEVFusion's layout.
        lidar_aug (Tensor[B, 4, 4]): BEV augmentation, ``X_aug = lidar_aug @ X``.
        image_size: ``(H, W)`` of the network input, or None when not recorded.
    """

    lidar2img: Tensor
    img_aug: Tensor
    lidar_aug: Tensor
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        b, n = self.lidar2img.shape[:2] if self.lidar2img.dim() == 4 else (None, None)
        for name, t, shape in (('lidar2img', self.lidar2img, (b, n, 4, 4)),
                               ('img_aug', self.img_aug, (b, n, 4, 4)),
                               ('lidar_aug', self.lidar_aug, (b, 4, 4))):
            if not isinstance(t, Tensor) or b is None or tuple(t.shape) != shape:
                raise ValueError(f'CameraInputs.{name} must be a tensor of shape (B, N, 4, 4) '
                                 f'/ (B, 4, 4) with B, N of lidar2img, got '
                                 f'{tuple(getattr(t, "shape", ())) or type(t).__name__}')

    @property
    def batch_size(self) -> int:
        return int(self.lidar2img.shape[0])

    @property
    def num_views(self) -> int:
        return int(self.lidar2img.shape[1])

    @classmethod
    def from_metainfo(cls, metas: Any, num_views: int, device: torch.device | str
                      ) -> 'CameraInputs':
        """From B metainfo dicts (or data samples) written by the data pipeline.

        Reads ``lidar2img`` and ``img_aug_matrix`` (N, 4, 4) and ``lidar_aug_matrix`` (4, 4)
        (the identity when no sample has one: no BEV augmentation stage ran), and the input
        size from ``pad_shape`` / ``img_shape``.
        """
        metas = metainfo_dicts(metas)

        def stack(key: str, shape: tuple) -> Tensor:
            mats = []
            for i, m in enumerate(metas):
                if key not in m:
                    raise KeyError(f"metainfo of sample {i} has no '{key}'; the pipeline must "
                                   f'load the cameras (LoadGaussianLSSMultiViewImages) and pack '
                                   f'them; keys: {sorted(m)}')
                t = _as_float64(m[key], f"metainfo['{key}'] of sample {i}", device)
                if tuple(t.shape) != shape:
                    raise ValueError(f"metainfo['{key}'] of sample {i} must have shape {shape}, "
                                     f'got {tuple(t.shape)}')
                mats.append(t)
            return torch.stack(mats)

        n = int(num_views)
        if all('lidar_aug_matrix' in m for m in metas):
            lidar_aug = stack('lidar_aug_matrix', (4, 4))
        elif any('lidar_aug_matrix' in m for m in metas):
            i = next(i for i, m in enumerate(metas) if 'lidar_aug_matrix' not in m)
            raise KeyError(f"metainfo of sample {i} has no 'lidar_aug_matrix' but other "
                           f'samples have one')
        else:
            lidar_aug = torch.eye(4, dtype=torch.float64, device=device).repeat(len(metas), 1, 1)
        return cls(stack('lidar2img', (n, 4, 4)), stack('img_aug_matrix', (n, 4, 4)),
                   lidar_aug, _input_size(metas))

    @classmethod
    def from_tensors(cls, batch_size: int, num_views: int, device: torch.device | str,
                     lidar2image: Tensor | None, camera_intrinsics: Tensor | None,
                     camera2lidar: Tensor | None, img_aug_matrix: Tensor | None,
                     lidar_aug_matrix: Tensor | None, metas: Any = None) -> 'CameraInputs':
        """From the tensors of mmdet3d BEVFusion's ``view_transform`` call.

        ``lidar2image`` wins; without it ``cam2img @ inv(camera2lidar)`` from
        ``camera_intrinsics`` and ``camera2lidar``. ``img_aug_matrix`` is required,
        ``lidar_aug_matrix`` defaults to the identity. ``metas`` give the input size only.
        """
        b, n = int(batch_size), int(num_views)

        def check(t: Any, name: str, shape: tuple) -> Tensor:
            if not isinstance(t, Tensor):
                t = _as_float64(t, name, device)
            if tuple(t.shape) != shape:
                raise ValueError(f'{name} must have shape {shape} (B, N from img_feats), got '
                                 f'{tuple(t.shape)}')
            return t.to(device=device, dtype=torch.float64)

        if lidar2image is not None:
            l2i = check(lidar2image, 'lidar2image', (b, n, 4, 4))
        elif camera_intrinsics is not None and camera2lidar is not None:
            if not isinstance(camera_intrinsics, Tensor) or camera_intrinsics.dim() != 4 or \
                    tuple(camera_intrinsics.shape[:2]) != (b, n):
                raise ValueError(f'camera_intrinsics must have shape ({b}, {n}, 4, 4), got '
                                 f'{tuple(getattr(camera_intrinsics, "shape", ()))}')
            l2i = lidar2img_from_intrinsics(camera_intrinsics.to(device),
                                            check(camera2lidar, 'camera2lidar', (b, n, 4, 4)))
        else:
            raise ValueError('lidar2image is None and camera_intrinsics + camera2lidar were '
                             'not both given')
        if img_aug_matrix is None:
            raise ValueError('img_aug_matrix is None: the image augmentation (BEVFusion '
                             'layout, identity without one) is required')
        aug = check(img_aug_matrix, 'img_aug_matrix', (b, n, 4, 4))
        if lidar_aug_matrix is not None:
            laug = check(lidar_aug_matrix, 'lidar_aug_matrix', (b, 4, 4))
        else:
            laug = torch.eye(4, dtype=torch.float64, device=device).repeat(b, 1, 1)
        size = None
        if metas is not None:
            meta_list = metainfo_dicts(metas)
            if len(meta_list) != b:
                raise ValueError(f'metas has {len(meta_list)} entries for a batch of {b}')
            size = _input_size(meta_list)
        return cls(l2i, aug, laug, size)


@dataclass
class ViewTransformAux:
    """What a view transformer's forward returns besides the BEV (detached, but for
    ``depth_logits``); the ``aux`` of :class:`ViewTransformResult`.

    Attributes:
        depth (Tensor[B, N, D, fH, fW]): the depth distributions over the bins.
        depth_mean (Tensor[B, N, fH, fW]): their means, metres.
        depth_var (Tensor[B, N, fH, fW]): GaussianLSS's variance along the ray that was
            splatted (metres²): the distribution's, or the predicted extent squared (None for
            LSS).
        opacity (Tensor[B, N, fH, fW]): GaussianLSS's opacities (None for LSS).
        num_gaussians: Gaussians built (B N fH fW), GaussianLSS.
        num_gaussians_retained: of them, above the opacity threshold.
        num_gaussians_retained_per_sample (Tensor[B]): the same per sample.
        retained_fraction: ``num_gaussians_retained / num_gaussians``.
        depth_extent (Tensor[B, N, fH, fW]): the predicted extent, metres
            (``spread='predicted'`` only).
        depth_var_distribution (Tensor[B, N, fH, fW]): the distribution's variance, unused
            for splatting (``spread='predicted'`` only).
        num_points, num_points_kept: LSS frustum points and those inside the grid.
        depth_logits (Tensor[B, N, D, fH, fW]): the depth logits, *not* detached: the one
            field a loss may use (``CameraBEVBase``'s ``depth_loss``).
    """

    depth: Tensor
    depth_mean: Tensor
    depth_var: Tensor | None = None
    opacity: Tensor | None = None
    num_gaussians: int | None = None
    num_gaussians_retained: int | None = None
    num_gaussians_retained_per_sample: Tensor | None = None
    retained_fraction: float | None = None
    depth_extent: Tensor | None = None
    depth_var_distribution: Tensor | None = None
    num_points: int | None = None
    num_points_kept: int | None = None
    depth_logits: Tensor | None = None

    def log_values(self, device: torch.device | str) -> dict[str, Tensor]:
        """Scalars to log next to the losses (no gradient; keys without ``loss``):
        ``vt_retained_fraction``, ``vt_num_gaussians_retained`` and ``vt_num_gaussians``
        (GaussianLSS; none for LSS). The counts are exact in float32 (below 2^24)."""
        out = {}
        for key in ('retained_fraction', 'num_gaussians_retained', 'num_gaussians'):
            value = getattr(self, key)
            if value is not None:
                out[f'vt_{key}'] = torch.as_tensor(value, dtype=torch.float32).mean().to(device)
        return out


class ViewTransformResult(NamedTuple):
    """What a view transformer's forward returns (``bev, aux = view_transform(x, cameras)``).

    Attributes:
        bev (Tensor[B, C, H, W]): the BEV feature map, the finest grid of the transformer's
            ``bev_scales`` in its ``bev_layout`` ((B, C, W, H) with ``'xy'``).
        aux (ViewTransformAux): what the forward saw besides the BEV; ``aux.depth_logits``
            keeps its graph (the depth loss trains through it), the rest is detached.
    """

    bev: Tensor
    aux: ViewTransformAux
