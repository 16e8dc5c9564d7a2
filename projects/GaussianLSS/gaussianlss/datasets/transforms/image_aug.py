"""Image augmentation stage: resize, crop, flip, rotate, with an exact camera model.

Every view gets one affine ``A`` (see :func:`..geometry.image_aug_affine`) in continuous pixel
coordinates, applied to the pixels (``cv2.resize`` for the scale, which also antialiases when
shrinking, then one ``cv2.warpAffine`` for crop/flip/rotation) and composed onto the view's
``img_aug_matrix`` (BEVFusion layout). Hence, for a point ``X`` of the (augmented) LiDAR
frame, :func:`..geometry.project_points` lands on the augmented pixel showing ``X``.

Settings used in the literature (1600x900 nuScenes input):

* GaussianLSS/CVT 224x480: ``final_size=(224, 480)``, ``resize_lim=None`` (fit the width:
  1600->480, 900->270), ``bot_pct_lim=(0, 0)`` (cut the top 46 rows), no rotation/flip.
* GaussianLSS 448x800: ``final_size=(448, 800)``, ``resize_lim=None`` (scale 0.5, cut 2 top rows).
* BEVDet-style: ``final_size=(256, 704)``, ``resize_lim=(0.38, 0.55)``, ``rot_lim=(-5.4, 5.4)``,
  ``rand_flip=True``, ``bot_pct_lim=(0.0, 0.0)``.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ..geometry import affine3_to_aug4, image_aug_affine

__all__ = ['GaussianLSSImageAug']

_INTERP = {'nearest': cv2.INTER_NEAREST, 'bilinear': cv2.INTER_LINEAR,
           'area': cv2.INTER_AREA, 'bicubic': cv2.INTER_CUBIC}


def _pair(value, name: str) -> tuple[float, float]:
    if value is None or len(value) != 2:
        raise ValueError(f'{name} must be a (low, high) pair, got {value!r}')
    lo, hi = float(value[0]), float(value[1])
    if hi < lo:
        raise ValueError(f'{name} must have low <= high, got {value!r}')
    return lo, hi


@TRANSFORMS.register_module()
class GaussianLSSImageAug(BaseTransform):
    """Resize, crop, flip and rotate every view, keeping ``img_aug_matrix`` exact.

    Per view (independently drawn in training)::

        s  = U(resize_lim)            or final_W / W when resize_lim is None; test: mean
        (newW, newH) = (round(W s), round(H s));  exact per-axis scales newW/W, newH/H are used
        crop_y = round((1 - bot_pct) * newH) - final_H   bot_pct ~ U(bot_pct_lim); test: mean
        crop_x = U(0, max(0, newW - final_W))  (integer);  test: centred
        flip   ~ Bernoulli(flip_prob) if rand_flip;  test: no
        rot    ~ U(rot_lim) degrees;            test: 0

    With ``bot_pct_lim=(0, 0)`` the crop keeps the bottom of the image (crops from the top).
    Areas outside the source image are filled with ``pad_value``.

    Reads ``img`` (list of (H, W, C)), ``img_aug_matrix`` (N, 4, 4). Writes ``img`` (list of
    (final_H, final_W, C)), ``img_aug_matrix`` (new @ old), ``img_shape``/``pad_shape``
    ``final_size``, and ``img_aug_params`` (list of dicts: scale, crop, flip, rotate).

    Args:
        final_size: ``(H, W)`` of the output images in pixels.
        resize_lim: ``(low, high)`` scale range, or None to fit the output width.
        bot_pct_lim: ``(low, high)`` fraction of the resized height cut from the bottom.
        rot_lim: ``(low, high)`` rotation range in degrees.
        rand_flip: random horizontal flips in training.
        flip_prob: probability of a flip when ``rand_flip``.
        test_mode: deterministic (mean scale, centred crop, no flip, no rotation).
        interpolation: 'auto' (area when shrinking, bilinear otherwise), 'nearest',
            'bilinear', 'area' or 'bicubic' for the resize; rotations are bilinear.
        pad_value: fill value of pixels outside the source image.
    """

    def __init__(self, final_size: Sequence[int] = (224, 480),
                 resize_lim: Sequence[float] | None = None,
                 bot_pct_lim: Sequence[float] = (0.0, 0.0),
                 rot_lim: Sequence[float] = (0.0, 0.0), rand_flip: bool = False,
                 flip_prob: float = 0.5, test_mode: bool = False, interpolation: str = 'auto',
                 pad_value: float = 0.0) -> None:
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

    def sample_params(self, height: int, width: int) -> dict:
        """Draw (or, in test mode, fix) the augmentation of one (height, width) view."""
        f_h, f_w = self.final_size
        if self.resize_lim is None:
            s = f_w / width
        elif self.test_mode:
            s = float(np.mean(self.resize_lim))
        else:
            s = float(np.random.uniform(*self.resize_lim))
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
        flip = bool(self.rand_flip and not self.test_mode and np.random.rand() < self.flip_prob)
        rot = 0.0 if self.test_mode else float(np.random.uniform(*self.rot_lim))
        return dict(resized_shape=(new_h, new_w), scale=(new_w / width, new_h / height),
                    crop=(crop_x, crop_y), flip=flip, rotate=rot)

    def apply(self, img: np.ndarray, params: dict) -> tuple[np.ndarray, np.ndarray]:
        """Warp one (H, W, C) image; return it and the 3x3 affine of the whole augmentation."""
        h, w = img.shape[:2]
        new_h, new_w = params['resized_shape']
        if self.interpolation == 'auto':
            interp = cv2.INTER_AREA if new_w < w else cv2.INTER_LINEAR
        else:
            interp = _INTERP[self.interpolation]
        resized = img if (new_h, new_w) == (h, w) else cv2.resize(img, (new_w, new_h),
                                                                  interpolation=interp)
        post = image_aug_affine((1.0, 1.0), params['crop'], params['flip'], params['rotate'],
                                self.final_size)
        # cv2 puts pixel centres on integers, ours are at +0.5: M_cv = T(-.5) @ post @ T(+.5).
        shift = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
        m_cv = np.linalg.inv(shift) @ post @ shift
        f_h, f_w = self.final_size
        chans = 1 if resized.ndim == 2 else resized.shape[2]
        out = cv2.warpAffine(resized, m_cv[:2], (f_w, f_h), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT,
                             borderValue=(self.pad_value,) * min(chans, 4))
        if out.ndim == 2 and resized.ndim == 3:
            out = out[..., None]
        full = post @ np.diag([params['scale'][0], params['scale'][1], 1.0])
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
        for i, img in enumerate(imgs):
            params = self.sample_params(*img.shape[:2])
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
        return (f'{self.__class__.__name__}(final_size={self.final_size}, '
                f'resize_lim={self.resize_lim}, bot_pct_lim={self.bot_pct_lim}, '
                f'rot_lim={self.rot_lim}, rand_flip={self.rand_flip}, '
                f'test_mode={self.test_mode}, interpolation={self.interpolation!r})')
