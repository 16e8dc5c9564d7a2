"""Losses on hand-made tensors: formulas, masking, visibility filtering."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from projects.GaussianLSS.gaussianlss.losses import (GaussianLSSCenternessLoss,
                                                     GaussianLSSFocalLoss, GaussianLSSOffsetLoss,
                                                     visibility_valid_mask)


def test_focal_matches_formula_and_mask():
    x = torch.tensor([[[[2.0, -1.0], [0.5, -3.0]]]])
    y = torch.tensor([[[[1.0, 0.0], [0.0, 1.0]]]])
    p = torch.sigmoid(x)
    pt = torch.where(y > 0, p, 1 - p)
    manual = -((1 - pt) ** 2) * torch.log(pt)
    loss = GaussianLSSFocalLoss(alpha=-1, gamma=2, loss_weight=1.0)
    assert torch.allclose(loss(x, y), manual.mean(), atol=1e-6)
    mask = torch.tensor([[[[True, False], [True, False]]]])
    assert torch.allclose(loss(x, y, mask), manual[mask].mean(), atol=1e-6)
    # an ignored pixel does not change the loss whatever its prediction
    x2 = x.clone()
    x2[0, 0, 0, 1] = 50.0
    assert torch.allclose(loss(x2, y, mask), loss(x, y, mask))
    # gamma 0 is binary cross-entropy; weight scales
    bce = F.binary_cross_entropy_with_logits(x, y)
    assert torch.allclose(GaussianLSSFocalLoss(gamma=0.0, loss_weight=3.0)(x, y), 3 * bce)


def test_centerness_and_offset():
    x = torch.zeros(1, 1, 2, 2)  # sigmoid = 0.5
    t = torch.tensor([[[[1.0, 0.5], [0.0, 0.25]]]])
    expected = ((0.5 - t) ** 2).mean()
    assert torch.allclose(GaussianLSSCenternessLoss(loss_weight=2.0)(x, t), 2 * expected)
    pred = torch.zeros(1, 2, 2, 2)
    tgt = torch.tensor([[[[1.0, 9.0], [2.0, 9.0]], [[-1.0, 9.0], [0.0, 9.0]]]])
    obj = torch.tensor([[[[True, False], [True, False]]]])  # (1, 1, 2, 2) broadcast over x/y
    # |1| + |2| + |-1| + |0| over 4 counted elements
    assert math.isclose(float(GaussianLSSOffsetLoss(loss_weight=0.1)(pred, tgt, obj)),
                        0.1 * 4.0 / 4, rel_tol=1e-6)
    # no object pixel: zero loss, no NaN
    assert float(GaussianLSSOffsetLoss()(pred, tgt, torch.zeros_like(obj))) == 0.0
    with pytest.raises(ValueError, match='same shape'):
        GaussianLSSOffsetLoss()(pred, tgt[:, :1])


def test_visibility_mask_ignores_low_visibility_objects_only():
    vis = torch.tensor([[0, 1, 2], [3, 4, 1]])
    assert visibility_valid_mask(vis, 2).tolist() == [[True, False, True],
                                                      [True, True, False]]
    assert visibility_valid_mask(vis, 0).all()
    assert visibility_valid_mask(vis, 4).tolist() == [[True, False, False],
                                                      [False, True, False]]
