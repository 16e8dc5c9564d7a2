"""Image augmentation stage: resize, crop or stretch, flip, rotate, with an exact camera model.

Every view gets one affine ``A`` (see :func:`...geometry.image_aug_affine`) in continuous pixel
coordinates (pixel centres at +0.5), composed onto the view's ``img_aug_matrix`` (BEVFusion
layout). Hence, for a point ``X`` of the (augmented) LiDAR frame,
:func:`...geometry.project_points_np` lands on the augmented pixel showing ``X``.

Pixels: with ``interpolation='nearest'`` one ``cv2.warpAffine`` (nearest) of the source by
``A`` itself, so output pixel ``(i, j)`` shows source pixel ``floor(A^-1 (j + .5, i + .5))``;
otherwise ``cv2.resize`` to about the scale of ``A`` (which antialiases when shrinking), then
one bilinear ``cv2.warpAffine`` for the rest (crop/stretch, flip, rotation).

Two ways to fit the output (``fit``):

* ``'crop'``: resize by ``s`` then cut a ``final_size`` window (BEVDet style).
* ``'stretch'``: resize by ``s``, cut the top rows, zoom about the centre of what is left, and
  map that region onto the whole ``final_size`` output (anisotropic scale; the full width is
  always kept). This is the augmentation of the GaussianLSS authors' segmentation code.

Settings (1600x900 nuScenes input):

* GaussianLSS authors' code, 224x480: ``fit='stretch'``, ``resize_lim=(0.294, 0.308)``,
  ``top_pct_lim=(0.17, 0.17)``, ``zoom_lim=(0.95, 1.05)``, ``rot_lim=(-2.5, 2.5)``,
  ``interpolation='nearest'``; at test scale 0.301: full width, source rows ~151-899.
* The same at 448x800: ``resize_lim=(0.495, 0.505)``, the rest unchanged.
* CVT-style fit of the width, no augmentation: ``final_size=(224, 480)``, ``resize_lim=None``
  (1600->480, 900->270), ``bot_pct_lim=(0, 0)`` (cut the top 46 rows).
* BEVDet-style: ``final_size=(256, 704)``, ``resize_lim=(0.38, 0.55)``, ``rot_lim=(-5.4, 5.4)``,
  ``rand_flip=True``, ``bot_pct_lim=(0.0, 0.0)``.
* GaussianLSS authors' detector (SparseBEV's ``RandomTransformImage``): ``final_size=(256,
  704)``, ``resize_lim=(0.38, 0.55)``, ``bot_pct_lim=(0.0, 0.0)``, no rotation,
  ``rand_flip=True``, ``shared_across_views=True`` (one draw per sample for all six views).
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import affine3_to_aug4, image_aug_affine

__all__ = ['GaussianLSSImageAug']

_INTERP = {'nearest': cv2.INTER_NEAREST, 'bilinear': cv2.INTER_LINEAR,
           'area': cv2.INTER_AREA, 'bicubic': cv2.INTER_CUBIC}
_FITS = ('crop', 'stretch')


def _pair(value, name: str) -> tuple[float, float]:
    if value is None or len(value) != 2:
        raise ValueError(f'{name} must be a (low, high) pair, got {value!r}')
    lo, hi = float(value[0]), float(value[1])
    if hi < lo:
        raise ValueError(f'{name} must have low <= high, got {value!r}')
    return lo, hi


@TRANSFORMS.register_module()
class GaussianLSSImageAug(BaseTransform):
    """Resize, crop or stretch, flip and rotate every view, keeping ``img_aug_matrix`` exact.

    Per view (independently drawn in training; one draw for all views of the sample with
    ``shared_across_views``), ``s = U(resize_lim)`` (test: the mean), or
    ``final_W / W`` when ``resize_lim`` is None; ``flip ~ Bernoulli(flip_prob)`` if
    ``rand_flip`` (test: no); ``rot ~ U(rot_lim)`` degrees (test: 0), counter-clockwise as
    displayed, about the output centre, after the flip.

    ``fit='crop'``::

        (newW, newH) = (round(W s), round(H s));  exact per-axis scales newW/W, newH/H are used
        crop_y = round((1 - bot_pct) * newH) - final_H   bot_pct ~ U(bot_pct_lim); test: mean
        crop_x = U(0, max(0, newW - final_W))  (integer);  test: centred

      With ``bot_pct_lim=(0, 0)`` the crop keeps the bottom of the image (crops from the top).

    ``fit='stretch'`` (in pixels of the image resized by ``s``)::

        (newW, newH) = (floor(W s), floor(H s))
        cut  = floor(top_pct * newH)          top_pct ~ U(top_pct_lim); test: mean
        zoom ~ U(zoom_lim);                   test: 1   (> 1 magnifies, < 1 shows more)
        dw = floor(newW (1 - zoom) / 2),  dh = floor((newH - cut)(1 - zoom) / 2)
        region: width  cw = newW + 2 dw,        centred on x = W s / 2
                height ch = newH - cut + 2 dh,  centred on y = (H s + cut) / 2
        u' = final_W / 2 + (s u - W s / 2) * final_W / cw
        v' = final_H / 2 + (s v - (H s + cut) / 2) * final_H / ch

      i.e. the region (about ``2 - zoom`` times the kept image along each axis) is stretched
      onto the whole output. At zoom 1 it spans the full width
      and the rows from ``cut`` to the bottom (up to the sub-pixel ``(H s - newH) / 2``).
      This is the affine of the GaussianLSS authors' ``RandomTransformImage`` (their pixel
      coordinates are continuous with centres at +0.5, as ours, since PIL's affine transform
      samples the source at the image of each output pixel centre); ``top_pct`` is their
      ``1 - crop_up_pct``.

    Areas outside the source image are filled with ``pad_value``.

    Reads ``img`` (list of (H, W, C)), ``img_aug_matrix`` (N, 4, 4). Writes ``img`` (list of
    (final_H, final_W, C)), ``img_aug_matrix`` (new @ old), ``img_shape``/``pad_shape``
    ``final_size``, and ``img_aug_params`` (list of dicts: resized_shape (of the resize step),
    scale (per-axis scale of the affine), crop, flip, rotate; with ``fit='stretch'`` also
    resize (``s``), top_cut (``cut``), zoom and region (``(left, top, right, bottom)`` of the
    source image, in source pixels, that fills the output before the rotation)).

    Args:
        final_size: ``(H, W)`` of the output images in pixels.
        resize_lim: ``(low, high)`` scale range, or None to fit the output width.
        bot_pct_lim: ``(low, high)`` fraction of the resized height cut from the bottom
            (``fit='crop'`` only).
        rot_lim: ``(low, high)`` rotation range in degrees.
        rand_flip: random horizontal flips in training.
        flip_prob: probability of a flip when ``rand_flip``.
        test_mode: deterministic (mean scale, mean cuts, centred crop, zoom 1, no flip, no
            rotation).
        interpolation: 'auto' (area when shrinking, bilinear otherwise), 'bilinear', 'area' or
            'bicubic' for the resize step (the warp after it is bilinear); 'nearest': one
            nearest-neighbour warp of the source by the whole affine.
        pad_value: fill value of pixels outside the source image.
        fit: 'crop' or 'stretch' (see above).
        top_pct_lim: ``(low, high)`` fraction of the resized height cut from the top
            (``fit='stretch'`` only), in ``[0, 1)``.
        zoom_lim: ``(low, high)`` centred zoom factor range, > 0 (``fit='stretch'`` only).
        shared_across_views: draw the parameters once per sample (from the first view's size)
            and apply them to every view, as SparseBEV's / the GaussianLSS authors' detector
            does; the views must then all have the first view's size. Each view's
            ``img_aug_matrix`` is still composed onto its own previous matrix.
    """

    def __init__(self, final_size: Sequence[int] = (224, 480),
                 resize_lim: Sequence[float] | None = None,
                 bot_pct_lim: Sequence[float] = (0.0, 0.0),
                 rot_lim: Sequence[float] = (0.0, 0.0), rand_flip: bool = False,
                 flip_prob: float = 0.5, test_mode: bool = False, interpolation: str = 'auto',
                 pad_value: float = 0.0, fit: str = 'crop',
                 top_pct_lim: Sequence[float] = (0.0, 0.0),
                 zoom_lim: Sequence[float] = (1.0, 1.0),
                 shared_across_views: bool = False) -> None:
        if len(final_size) != 2 or min(final_size) <= 0:
            raise ValueError(f'final_size must be (H, W) > 0, got {final_size!r}')
        self.final_size = (int(final_size[0]), int(final_size[1]))
        self.resize_lim = None if resize_lim is None else _pair(resize_lim, 'resize_lim')
        if self.resize_lim is not None and self.resize_lim[0] <= 0:
            raise ValueError(f'resize_lim must be positive, got {resize_lim!r}')
        self.bot_pct_lim = _pair(bot_pct_lim, 'bot_pct_lim')
        if not (0.0 <= self.bot_pct_lim[0] and self.bot_pct_lim[1] < 1.0):
            raise ValueError(f'bot_pct_lim must lie in [0, 1), got {bot_pct_lim!r}')
        self.rot_lim = _pair(rot_lim, 'rot_lim')
        self.rand_flip = bool(rand_flip)
        if not 0.0 <= flip_prob <= 1.0:
            raise ValueError(f'flip_prob must be in [0, 1], got {flip_prob}')
        self.flip_prob = float(flip_prob)
        self.test_mode = bool(test_mode)
        if interpolation != 'auto' and interpolation not in _INTERP:
            raise ValueError(f"interpolation must be 'auto' or one of {sorted(_INTERP)}, "
                             f'got {interpolation!r}')
        self.interpolation = interpolation
        self.pad_value = float(pad_value)
        if fit not in _FITS:
            raise ValueError(f'fit must be one of {_FITS}, got {fit!r}')
        self.fit = fit
        self.top_pct_lim = _pair(top_pct_lim, 'top_pct_lim')
        if not (0.0 <= self.top_pct_lim[0] and self.top_pct_lim[1] < 1.0):
            raise ValueError(f'top_pct_lim must lie in [0, 1), got {top_pct_lim!r}')
        self.zoom_lim = _pair(zoom_lim, 'zoom_lim')
        self.shared_across_views = bool(shared_across_views)
        if self.zoom_lim[0] <= 0:
            raise ValueError(f'zoom_lim must be positive, got {zoom_lim!r}')
        if fit == 'crop':
            if self.top_pct_lim != (0.0, 0.0):
                raise ValueError(f"top_pct_lim needs fit='stretch' (fit='crop' cuts with "
                                 f'bot_pct_lim), got top_pct_lim={top_pct_lim!r}')
            if self.zoom_lim != (1.0, 1.0):
                raise ValueError(f"zoom_lim needs fit='stretch', got zoom_lim={zoom_lim!r}")
        elif self.bot_pct_lim != (0.0, 0.0):
            raise ValueError(f"bot_pct_lim is for fit='crop'; with fit='stretch' cut the top "
                             f'with top_pct_lim, got bot_pct_lim={bot_pct_lim!r}')

    def _draw_scale(self, width: int) -> float:
        if self.resize_lim is None:
            return self.final_size[1] / width
        if self.test_mode:
            return float(np.mean(self.resize_lim))
        return float(np.random.uniform(*self.resize_lim))

    def _draw_flip_rot(self) -> tuple[bool, float]:
        flip = bool(self.rand_flip and not self.test_mode and np.random.rand() < self.flip_prob)
        rot = 0.0 if self.test_mode else float(np.random.uniform(*self.rot_lim))
        return flip, rot

    def sample_params(self, height: int, width: int) -> dict:
        """Draw (or, in test mode, fix) the augmentation of one (height, width) view."""
        if self.fit == 'stretch':
            return self._sample_stretch(height, width)
        f_h, f_w = self.final_size
        s = self._draw_scale(width)
        new_w, new_h = max(1, int(round(width * s))), max(1, int(round(height * s)))
        if self.test_mode:
            bot = float(np.mean(self.bot_pct_lim))
        else:
            bot = float(np.random.uniform(*self.bot_pct_lim))
        crop_y = int(round((1.0 - bot) * new_h)) - f_h
        if self.test_mode:
            crop_x = int(max(0, new_w - f_w) // 2)
        else:
            crop_x = int(np.random.randint(0, max(0, new_w - f_w) + 1))
        flip, rot = self._draw_flip_rot()
        return dict(resized_shape=(new_h, new_w), scale=(new_w / width, new_h / height),
                    crop=(crop_x, crop_y), flip=flip, rotate=rot)

    def _sample_stretch(self, height: int, width: int) -> dict:
        f_h, f_w = self.final_size
        s = self._draw_scale(width)
        new_w, new_h = int(width * s), int(height * s)
        if self.test_mode:
            top, zoom = float(np.mean(self.top_pct_lim)), 1.0
        else:
            top = float(np.random.uniform(*self.top_pct_lim))
            zoom = float(np.random.uniform(*self.zoom_lim))
        cut = int(top * new_h)
        # whole pixels (rounded down) added on each side of the region: > 0 when zoom < 1
        dw = float(new_w * (1.0 - zoom) // 2)
        dh = float((new_h - cut) * (1.0 - zoom) // 2)
        cw, ch = new_w + 2.0 * dw, new_h - cut + 2.0 * dh
        if cw <= 0 or ch <= 0:
            raise ValueError(f'zoom_lim={self.zoom_lim} leaves an empty region of the '
                             f'{width}x{height} image at scale {s:.4g} (zoom {zoom:.4g})')
        sx, sy = s * f_w / cw, s * f_h / ch
        # top-left corner of the region in the scaled (sx, sy) image
        crop = ((width * s - cw) / 2.0 * f_w / cw, (height * s + cut - ch) / 2.0 * f_h / ch)
        # the resize step (not used with 'nearest') goes to about the affine's scale
        resized = (max(1, int(round(height * sy))), max(1, int(round(width * sx))))
        flip, rot = self._draw_flip_rot()
        region = (crop[0] / sx, crop[1] / sy, (crop[0] + f_w) / sx, (crop[1] + f_h) / sy)
        return dict(resized_shape=resized, scale=(sx, sy), crop=crop, flip=flip, rotate=rot,
                    resize=s, top_cut=cut, zoom=zoom, region=region)

    def apply(self, img: np.ndarray, params: dict) -> tuple[np.ndarray, np.ndarray]:
        """Warp one (H, W, C) image; return it and the 3x3 affine of the whole augmentation."""
        h, w = img.shape[:2]
        new_h, new_w = params['resized_shape']
        pre = (new_w / w, new_h / h)  # scale of the resize step
        # the rest of the affine after the resize step (identity scale with fit='crop')
        post = image_aug_affine((params['scale'][0] / pre[0], params['scale'][1] / pre[1]),
                                params['crop'], params['flip'], params['rotate'],
                                self.final_size)
        full = post @ np.diag([pre[0], pre[1], 1.0])
        if self.interpolation == 'nearest':
            src, m, flags = img, full, cv2.INTER_NEAREST
        else:
            if self.interpolation == 'auto':
                interp = cv2.INTER_AREA if new_w < w else cv2.INTER_LINEAR
            else:
                interp = _INTERP[self.interpolation]
            src = img if (new_h, new_w) == (h, w) else cv2.resize(img, (new_w, new_h),
                                                                  interpolation=interp)
            m, flags = post, cv2.INTER_LINEAR
        # cv2 puts pixel centres on integers, ours are at +0.5: M_cv = T(-.5) @ M @ T(+.5).
        shift = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
        m_cv = np.linalg.inv(shift) @ m @ shift
        f_h, f_w = self.final_size
        chans = 1 if src.ndim == 2 else src.shape[2]
        out = cv2.warpAffine(src, m_cv[:2], (f_w, f_h), flags=flags,
                             borderMode=cv2.BORDER_CONSTANT,
                             borderValue=(self.pad_value,) * min(chans, 4))
        if out.ndim == 2 and src.ndim == 3:
            out = out[..., None]
        return out, full

    def transform(self, results: dict) -> dict:
        imgs = results.get('img')
        if not isinstance(imgs, list) or not imgs:
            raise KeyError("GaussianLSSImageAug needs results['img'] as a list of views; run "
                           'LoadGaussianLSSMultiViewImages first')
        n = len(imgs)
        old = np.asarray(results.get('img_aug_matrix', np.tile(np.eye(4), (n, 1, 1))),
                         dtype=np.float64)
        if old.shape != (n, 4, 4):
            raise ValueError(f"results['img_aug_matrix'] must be ({n}, 4, 4), got {old.shape}")
        new_imgs, mats, params_all = [], [], []
        shared = None
        if self.shared_across_views:
            size = imgs[0].shape[:2]
            other = [i for i, img in enumerate(imgs) if img.shape[:2] != size]
            if other:
                raise ValueError(f'GaussianLSSImageAug(shared_across_views=True): all views '
                                 f'must have the first view\'s size {tuple(size)}; views '
                                 f'{other} differ')
            shared = self.sample_params(*size)
        for i, img in enumerate(imgs):
            params = dict(shared) if shared is not None else self.sample_params(*img.shape[:2])
            out, affine = self.apply(img, params)
            new_imgs.append(out)
            mats.append(affine3_to_aug4(affine) @ old[i])
            params_all.append(params)
        results['img'] = new_imgs
        results['img_aug_matrix'] = np.stack(mats)
        results['img_shape'] = self.final_size
        results['pad_shape'] = self.final_size
        results['img_aug_params'] = params_all
        return results

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(final_size={self.final_size}, fit={self.fit!r}, '
                f'resize_lim={self.resize_lim}, bot_pct_lim={self.bot_pct_lim}, '
                f'top_pct_lim={self.top_pct_lim}, zoom_lim={self.zoom_lim}, '
                f'rot_lim={self.rot_lim}, rand_flip={self.rand_flip}, '
                f'test_mode={self.test_mode}, interpolation={self.interpolation!r}, '
                f'shared_across_views={self.shared_across_views})')
