"""GridMask on the normalised camera images of a training batch (the authors' detector).

The GaussianLSS authors' detector (as SparseBEV and BEVFormer before it) masks its images in
training with GridMask (Chen et al., 2020): a square grid of period ``d`` whose lines, ``l``
pixels wide, are kept while the ``(d - l) x (d - l)`` cells between them are set to zero. On
normalised images zero is the dataset's mean colour. Per batch:

* with probability ``1 - prob`` nothing happens;
* otherwise ``d ~ U{2, ..., H - 1}``, ``l = clip(round(d * ratio), 1, d - 1)``, offsets
  ``s_y, s_x ~ U{0, ..., d - 1}``; the grid is drawn on a 1.5H x 1.5W canvas (lines at
  ``s + k d`` for k < 1.5H // d rows, 1.5W // d columns) and its centre H x W is the mask;
* the one mask multiplies every image of the batch (every sample, every camera, every
  channel), as the authors' ``x.view(-1, h, w) * mask``.

Draws come from numpy's global generator, which ``GaussianLSSIterSeedHook`` (default runtime)
seeds from ``randomness.seed`` and the iteration before every training iteration, so a resumed
run draws the same masks (engine/exact_resume.py).
Used as ``Det3DDataPreprocessor(batch_augments=[dict(type='GaussianLSSGridMask')])``: the
preprocessor calls it after normalisation and only in training.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from mmdet3d.registry import MODELS

__all__ = ['GaussianLSSGridMask', 'grid_mask']


def grid_mask(height: int, width: int, period: int, line: int, start_y: int,
              start_x: int) -> np.ndarray:
    """(height, width) float32 mask: 1 on the grid lines, 0 in the cells between them."""
    canvas_h, canvas_w = int(1.5 * height), int(1.5 * width)
    lines = np.zeros((canvas_h, canvas_w), np.float32)
    for k in range(canvas_h // period):
        s = period * k + start_y
        lines[s:min(s + line, canvas_h), :] = 1.0
    for k in range(canvas_w // period):
        s = period * k + start_x
        lines[:, s:min(s + line, canvas_w)] = 1.0
    top, left = (canvas_h - height) // 2, (canvas_w - width) // 2
    return lines[top:top + height, left:left + width]


@MODELS.register_module()
class GaussianLSSGridMask(nn.Module):
    """GridMask as a ``batch_augments`` entry of the data preprocessor (module docstring).

    Args:
        ratio: line width as a fraction of the period (0.5: about a quarter of each image
            is zeroed, theirs).
        prob: probability that a batch is masked (0.7, theirs).
    """

    def __init__(self, ratio: float = 0.5, prob: float = 0.7) -> None:
        super().__init__()
        if not 0.0 < ratio < 1.0:
            raise ValueError(f'GaussianLSSGridMask: ratio must lie in (0, 1), got {ratio}')
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f'GaussianLSSGridMask: prob must lie in [0, 1], got {prob}')
        self.ratio = float(ratio)
        self.prob = float(prob)

    def forward(self, imgs: torch.Tensor, data_samples=None):
        if imgs.dim() < 3:
            raise ValueError(f'GaussianLSSGridMask: imgs must be (..., H, W) images, got shape '
                             f'{tuple(imgs.shape)}')
        height, width = imgs.shape[-2:]
        if height < 3:
            raise ValueError(f'GaussianLSSGridMask: images need H >= 3, got {height}')
        if np.random.rand() > self.prob:
            return imgs, data_samples
        period = int(np.random.randint(2, height))
        line = min(max(int(period * self.ratio + 0.5), 1), period - 1)
        start_y = int(np.random.randint(period))
        start_x = int(np.random.randint(period))
        mask = grid_mask(height, width, period, line, start_y, start_x)
        return imgs * torch.from_numpy(mask).to(imgs), data_samples
