r"""The camera chain: image augmentation matrices, the projection of points (numpy and torch)
and its exact inverse, the rays of the feature pixels (torch).

The view transformers turn image pixels into 3D points of the (augmented) BEV frame with
:func:`camera_rays` / :func:`unproject_pixels`; the data pipeline, the pictures and the tools
project points with :func:`project_points_np` (one sample, numpy), :func:`project_points` is
its batched torch twin. The torch functions are pure functions of tensors.

The conventions of the package docstring (:mod:`projects.GaussianLSS.gaussianlss.geometry`),
in detail:

* **Feature pixel centres.** Feature pixel ``(row i, column j)`` of a map with stride
  ``(s_y, s_x)`` is the point ``((j + 0.5) s_x, (i + 0.5) s_y)`` of the augmented image
  (continuous coordinates, image pixel ``(r, c)`` covers ``[c, c+1) x [r, r+1)``). The stride
  is ``image_size / feature_size`` per axis unless given. (The official GaussianLSS code
  samples ``linspace(0, 1, fW) * W``, which puts the first and last feature pixels on the image
  border; we do not copy that.)
* **Camera chain** (forward: :func:`project_points_np`, :func:`project_points`). For a point
  ``X`` of the augmented LiDAR frame::

      Y = inv(L) @ [X, 1]                      L = lidar_aug_matrix
      P = M @ Y,  d = P[2],  (u, v) = P[:2] / d     M = lidar2img (= cam2img @ lidar2cam)
      p' = A @ (u, v) + t                      A = img_aug_matrix[:2, :2], t = img_aug_matrix[:2, 3]

  ``img_aug_matrix`` has BEVFusion's layout and acts after the perspective divide; its depth
  row is the identity, so ``d`` (the camera z-depth, metres) is unchanged.
* **Exact inverse** (:func:`camera_rays`, :func:`unproject_pixels`). Only ``P[:3]`` enters the
  projection, so for a pixel ``p'`` and depth ``d``::

      (u, v) = inv(A) @ (p' - t)
      Y[:3]  = inv(M3) @ (d [u, v, 1] - m)     M3 = M[:3, :3], m = M[:3, 3]
      X      = L3 @ Y[:3] + l                  L3 = L[:3, :3], l = L[:3, 3]

  which is affine in ``d``: ``X = o + d r`` with the ray origin (camera centre)
  ``o = l - L3 inv(M3) m`` and direction ``r = L3 inv(M3) H [p', 1]``,
  ``H = [[inv(A), -inv(A) t], [0, 0, 1]]``. ``r`` is scaled so that moving one unit of ``d``
  moves one metre of camera depth (it is not unit length).
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = [
    'image_aug_affine', 'affine3_to_aug4', 'check_img_aug_matrix', 'check_lidar_aug_matrix',
    'lidar2img_from_intrinsics', 'project_points_np', 'project_points', 'CameraRays',
    'feature_pixel_centers', 'resolve_feature_stride', 'ray_matrices', 'camera_rays',
    'unproject_pixels',
]

_ATOL = 1e-6


def _check_shape(t: Tensor, name: str, shape: tuple) -> None:
    if not isinstance(t, Tensor):
        raise TypeError(f'{name} must be a torch.Tensor, got {type(t).__name__}')
    if t.dim() != len(shape) or any(e is not None and s != e for s, e in zip(t.shape, shape)):
        want = tuple('*' if e is None else e for e in shape)
        raise ValueError(f'{name} must have shape {want}, got {tuple(t.shape)}')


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


def check_img_aug_matrix(img_aug_matrix: Tensor, name: str = 'img_aug_matrix') -> None:
    """Check BEVFusion's layout: only ``[:2, :2]`` and ``[:2, 3]`` differ from the identity.

    A depth row other than ``[0, 0, 1, 0]`` (the depth would change) or a non-zero
    ``[:2, 2]`` (a depth-dependent pixel shift) is not an image augmentation.

    Raises:
        ValueError: naming ``name`` and the offending entries.
    """
    _check_shape(img_aug_matrix, name, (None, None, 4, 4))
    m = img_aug_matrix.detach().double()
    eye = torch.eye(4, dtype=m.dtype, device=m.device)
    bad = ((m[..., 2:, :] - eye[2:]).abs().amax() > _ATOL) or (m[..., :2, 2].abs().amax() > _ATOL)
    if bool(bad):
        raise ValueError(f'{name} must have BEVFusion\'s layout (2x2 linear part in [:2, :2], '
                         'translation in [:2, 3], rows 2 and 3 and column 2 of the identity), '
                         f'got e.g.\n{m.reshape(-1, 4, 4)[0].cpu().numpy()}')
    if not bool(torch.isfinite(m).all()):
        raise ValueError(f'{name} has non-finite entries')
    det = torch.linalg.det(m[..., :2, :2])
    if bool((det.abs() < 1e-12).any()):
        raise ValueError(f'{name}: the 2x2 linear part [:2, :2] is singular (det {det.min()})')


def check_lidar_aug_matrix(lidar_aug_matrix: Tensor, name: str = 'lidar_aug_matrix') -> None:
    """Check a (B, 4, 4) affine BEV augmentation: last row ``[0, 0, 0, 1]``, finite."""
    _check_shape(lidar_aug_matrix, name, (None, 4, 4))
    m = lidar_aug_matrix.detach().double()
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=m.dtype, device=m.device)
    if not bool(torch.isfinite(m).all()) or bool((m[:, 3] - last).abs().amax() > _ATOL):
        raise ValueError(f'{name} must be finite affine 4x4 matrices with last row '
                         f'[0, 0, 0, 1], got e.g.\n{m[0].cpu().numpy()}')


def lidar2img_from_intrinsics(camera_intrinsics: Tensor, camera2lidar: Tensor) -> Tensor:
    """``lidar2img = cam2img @ inv(camera2lidar)`` (BEVFusion's ``camera_intrinsics``).

    Args:
        camera_intrinsics (Tensor[B, N, 3|4, 3|4]): ``cam2img`` (3x3 is padded to 4x4).
        camera2lidar (Tensor[B, N, 4, 4]): camera -> LiDAR (original frame), metres.

    Returns:
        Tensor[B, N, 4, 4] float64.
    """
    if not isinstance(camera_intrinsics, Tensor) or camera_intrinsics.dim() != 4 or \
            tuple(camera_intrinsics.shape[-2:]) not in ((3, 3), (4, 4)):
        shape = getattr(camera_intrinsics, 'shape', None)
        raise ValueError(f'camera_intrinsics must have shape (B, N, 4, 4) or (B, N, 3, 3), '
                         f'got {tuple(shape) if shape is not None else type(camera_intrinsics)}')
    _check_shape(camera2lidar, 'camera2lidar', tuple(camera_intrinsics.shape[:2]) + (4, 4))
    k = camera_intrinsics.double()
    if k.shape[-1] == 3:
        k4 = torch.eye(4, dtype=k.dtype, device=k.device).expand(*k.shape[:2], 4, 4).clone()
        k4[..., :3, :3] = k
        k = k4
    c2l_inv, info = torch.linalg.inv_ex(camera2lidar.double())
    if bool((info != 0).any()):
        raise ValueError('camera2lidar is singular for some view')
    return k @ c2l_inv


def project_points_np(points: np.ndarray, lidar2img: np.ndarray,
                      img_aug_matrix: np.ndarray | None = None,
                      lidar_aug_matrix: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Project points of the augmented LiDAR frame onto the augmented image(s) (numpy).

    The camera chain of the module docstring for one sample; :func:`project_points` is the
    batched torch twin.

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


def project_points(points: Tensor, lidar2img: Tensor, img_aug_matrix: Tensor,
                   lidar_aug_matrix: Tensor) -> tuple[Tensor, Tensor]:
    """Project points of the augmented LiDAR frame into every augmented view (torch, batched).

    The torch twin of :func:`project_points_np` (the same chain), the exact forward of
    :func:`unproject_pixels`.

    Args:
        points (Tensor[B, P, 3]): metres, augmented LiDAR frame.
        lidar2img, img_aug_matrix, lidar_aug_matrix: see :func:`ray_matrices`.

    Returns:
        ``pixels`` (Tensor[B, N, P, 2], augmented-image ``(x, y)``) and ``depths``
        (Tensor[B, N, P], metres, negative behind the camera), float64.
    """
    _check_shape(lidar2img, 'lidar2img', (None, None, 4, 4))
    b, n = lidar2img.shape[:2]
    _check_shape(points, 'points', (b, None, 3))
    _check_shape(img_aug_matrix, 'img_aug_matrix', (b, n, 4, 4))
    _check_shape(lidar_aug_matrix, 'lidar_aug_matrix', (b, 4, 4))
    pts = points.double()
    hom = torch.cat([pts, torch.ones_like(pts[..., :1])], dim=-1)  # (B, P, 4)
    orig = hom @ torch.linalg.inv(lidar_aug_matrix.double()).transpose(-1, -2)
    proj = torch.einsum('bnij,bpj->bnpi', lidar2img.double(), orig)
    depth = proj[..., 2]
    safe = torch.where(depth.abs() < 1e-9, torch.full_like(depth, 1e-9), depth)
    uv = proj[..., :2] / safe[..., None]
    aug = img_aug_matrix.double()
    pix = torch.einsum('bnij,bnpj->bnpi', aug[..., :2, :2], uv) + aug[..., None, :2, 3]
    return pix, depth


class CameraRays(NamedTuple):
    """Rays of a pixel grid: ``X(d) = origins[..., None, None, :] + d * directions``.

    Attributes:
        origins (Tensor[B, N, 3]): camera centres in the augmented LiDAR frame, metres.
        directions (Tensor[B, N, fH, fW, 3]): metres per metre of camera depth.
    """

    origins: Tensor
    directions: Tensor

    def points(self, depths: Tensor) -> Tensor:
        """Points at the given camera depths.

        Args:
            depths (Tensor[D] or Tensor[B, N, D, fH, fW]): camera z-depths in metres.

        Returns:
            Tensor[B, N, D, fH, fW, 3] in metres, augmented LiDAR frame.
        """
        o = self.origins[:, :, None, None, None, :]
        r = self.directions[:, :, None]
        if depths.dim() == 1:
            d = depths.to(r.dtype).view(1, 1, -1, 1, 1, 1)
        elif depths.dim() == 5:
            d = depths.to(r.dtype).unsqueeze(-1)
        else:
            raise ValueError(f'depths must be (D,) or (B, N, D, fH, fW), got '
                             f'{tuple(depths.shape)}')
        return o + d * r


def resolve_feature_stride(feature_size: Sequence[int],
                           image_size: Sequence[int] | None = None,
                           feature_stride: float | Sequence[float] | None = None
                           ) -> tuple[float, float]:
    """The ``(s_y, s_x)`` stride in image pixels per feature pixel.

    ``feature_stride`` wins when given (a number or a ``(s_y, s_x)`` pair); otherwise
    ``image_size / feature_size`` per axis (exact when the image size is a multiple of the
    backbone's stride).

    Args:
        feature_size: ``(fH, fW)``.
        image_size: ``(H, W)`` of the (augmented, padded) network input, pixels.
        feature_stride: explicit stride.

    Raises:
        ValueError: if neither is given or a value is not positive.
    """
    f_h, f_w = int(feature_size[0]), int(feature_size[1])
    if feature_stride is not None:
        if isinstance(feature_stride, (int, float)):
            s = (float(feature_stride), float(feature_stride))
        else:
            if len(feature_stride) != 2:
                raise ValueError(f'feature_stride must be a number or (s_y, s_x), got '
                                 f'{feature_stride!r}')
            s = (float(feature_stride[0]), float(feature_stride[1]))
    elif image_size is not None:
        if len(image_size) != 2:
            raise ValueError(f'image_size must be (H, W), got {image_size!r}')
        s = (float(image_size[0]) / f_h, float(image_size[1]) / f_w)
    else:
        raise ValueError('the feature stride is unknown: give image_size (H, W) or '
                         'feature_stride to the view transform, or cameras with an image_size '
                         "(CameraInputs.from_metainfo reads metas' 'img_shape'/'pad_shape')")
    if min(s) <= 0:
        raise ValueError(f'the feature stride must be positive, got (s_y, s_x) = {s}')
    return s


def feature_pixel_centers(feature_size: Sequence[int], stride: Sequence[float],
                          device: torch.device | str | None = None,
                          dtype: torch.dtype = torch.float32) -> Tensor:
    """Image coordinates of the feature pixel centres.

    Args:
        feature_size: ``(fH, fW)``.
        stride: ``(s_y, s_x)`` image pixels per feature pixel.

    Returns:
        Tensor[fH, fW, 2]: ``[..., 0] = (j + 0.5) s_x`` (image x), ``[..., 1] = (i + 0.5) s_y``
        (image y), pixels of the augmented image.
    """
    f_h, f_w = int(feature_size[0]), int(feature_size[1])
    ys = (torch.arange(f_h, device=device, dtype=torch.float64) + 0.5) * float(stride[0])
    xs = (torch.arange(f_w, device=device, dtype=torch.float64) + 0.5) * float(stride[1])
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing='ij')
    return torch.stack([grid_x, grid_y], dim=-1).to(dtype)


def ray_matrices(lidar2img: Tensor, img_aug_matrix: Tensor,
                 lidar_aug_matrix: Tensor) -> tuple[Tensor, Tensor]:
    """Per-view origin ``o`` and matrix ``R`` with ``X(p', d) = o + d R [p'_x, p'_y, 1]``.

    See the module docstring for the derivation (exact inverse of :func:`project_points`).
    Computed in float64.

    Args:
        lidar2img (Tensor[B, N, 4, 4]): ``cam2img @ lidar2cam`` (original LiDAR frame).
        img_aug_matrix (Tensor[B, N, 4, 4]): BEVFusion layout, see
            :func:`check_img_aug_matrix`.
        lidar_aug_matrix (Tensor[B, 4, 4]): ``X_aug = lidar_aug_matrix @ X_orig``.

    Returns:
        ``origins`` (Tensor[B, N, 3], metres) and ``R`` (Tensor[B, N, 3, 3]), float64.

    Raises:
        ValueError: on wrong shapes, a singular ``lidar2img[:3, :3]`` or a bad layout.
    """
    _check_shape(lidar2img, 'lidar2img', (None, None, 4, 4))
    b, n = lidar2img.shape[:2]
    _check_shape(img_aug_matrix, 'img_aug_matrix', (b, n, 4, 4))
    _check_shape(lidar_aug_matrix, 'lidar_aug_matrix', (b, 4, 4))
    check_img_aug_matrix(img_aug_matrix)
    check_lidar_aug_matrix(lidar_aug_matrix)
    m = lidar2img.double()
    m3_inv, info = torch.linalg.inv_ex(m[..., :3, :3])
    if bool((info != 0).any()) or not bool(torch.isfinite(m3_inv).all()):
        raise ValueError('lidar2img[..., :3, :3] is singular for some view; it must be '
                         'cam2img @ lidar2cam of a pinhole camera')
    aug = img_aug_matrix.double()
    a_inv = torch.linalg.inv(aug[..., :2, :2])
    h = torch.zeros(b, n, 3, 3, dtype=torch.float64, device=m.device)
    h[..., :2, :2] = a_inv
    h[..., :2, 2] = -(a_inv @ aug[..., :2, 3:4]).squeeze(-1)
    h[..., 2, 2] = 1.0
    laug = lidar_aug_matrix.double()[:, None]  # (B, 1, 4, 4)
    l3 = laug[..., :3, :3]
    origins = laug[..., :3, 3] - (l3 @ m3_inv @ m[..., :3, 3:4]).squeeze(-1)
    rmat = l3 @ m3_inv @ h
    return origins, rmat


def camera_rays(feature_size: Sequence[int], stride: Sequence[float], lidar2img: Tensor,
                img_aug_matrix: Tensor, lidar_aug_matrix: Tensor,
                dtype: torch.dtype = torch.float32) -> CameraRays:
    """Rays through the feature pixel centres of every view.

    Args:
        feature_size: ``(fH, fW)``.
        stride: ``(s_y, s_x)`` image pixels per feature pixel (pixel-centre convention of the
            module docstring).
        lidar2img (Tensor[B, N, 4, 4]), img_aug_matrix (Tensor[B, N, 4, 4]),
        lidar_aug_matrix (Tensor[B, 4, 4]): see :func:`ray_matrices`.
        dtype: dtype of the returned tensors (the matrices are combined in float64 first).

    Returns:
        :class:`CameraRays` with origins (B, N, 3) and directions (B, N, fH, fW, 3).
    """
    origins, rmat = ray_matrices(lidar2img, img_aug_matrix, lidar_aug_matrix)
    pix = feature_pixel_centers(feature_size, stride, device=rmat.device, dtype=torch.float64)
    pix_h = torch.cat([pix, torch.ones_like(pix[..., :1])], dim=-1)  # (fH, fW, 3)
    directions = torch.einsum('bnij,hwj->bnhwi', rmat, pix_h)
    return CameraRays(origins.to(dtype), directions.to(dtype))


def unproject_pixels(pixels: Tensor, depths: Tensor, lidar2img: Tensor, img_aug_matrix: Tensor,
                     lidar_aug_matrix: Tensor) -> Tensor:
    """Exact inverse of :func:`project_points` for arbitrary pixels.

    Args:
        pixels (Tensor[B, N, P, 2]): augmented-image coordinates ``(x, y)``, pixels.
        depths (Tensor[B, N, P]): camera z-depths, metres.
        lidar2img, img_aug_matrix, lidar_aug_matrix: see :func:`ray_matrices`.

    Returns:
        Tensor[B, N, P, 3] float64 points of the augmented LiDAR frame, metres.
    """
    origins, rmat = ray_matrices(lidar2img, img_aug_matrix, lidar_aug_matrix)
    b, n = origins.shape[:2]
    _check_shape(pixels, 'pixels', (b, n, None, 2))
    _check_shape(depths, 'depths', (b, n, pixels.shape[2]))
    pix = pixels.double()
    pix_h = torch.cat([pix, torch.ones_like(pix[..., :1])], dim=-1)
    dirs = torch.einsum('bnij,bnpj->bnpi', rmat, pix_h)
    return origins[:, :, None] + depths.double()[..., None] * dirs
