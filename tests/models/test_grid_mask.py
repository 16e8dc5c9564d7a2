"""GaussianLSSGridMask: the authors' GridMask as a batch augmentation of the preprocessor."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[2]


def _on_line(coord: int, start: int, period: int, line: int, count: int) -> bool:
    return any(period * k + start <= coord < period * k + start + line for k in range(count))


@pytest.mark.parametrize('size,period,line,sy,sx', [
    ((16, 44), 5, 3, 0, 4), ((24, 24), 2, 1, 1, 0), ((9, 31), 8, 4, 7, 2)])
def test_mask_is_the_grid_lines_of_the_centred_canvas(size, period, line, sy, sx):
    from projects.GaussianLSS.gaussianlss.data_preprocessors.grid_mask import grid_mask

    h, w = size
    mask = grid_mask(h, w, period, line, sy, sx)
    assert mask.shape == (h, w) and mask.dtype == np.float32
    ch, cw = int(1.5 * h), int(1.5 * w)
    top, left = (ch - h) // 2, (cw - w) // 2
    for r in range(h):
        for c in range(w):
            kept = (_on_line(r + top, sy, period, line, ch // period)
                    or _on_line(c + left, sx, period, line, cw // period))
            assert mask[r, c] == float(kept), (r, c)


def test_draws_follow_the_authors_order_and_one_mask_covers_the_batch():
    """Seeded: rand (apply?), randint(2, H) period, randint(d) twice for the offsets; the
    mask multiplies every sample, camera and channel alike."""
    from projects.GaussianLSS.gaussianlss.data_preprocessors.grid_mask import (
        GaussianLSSGridMask, grid_mask)

    imgs = torch.randn(2, 6, 3, 32, 88)
    aug = GaussianLSSGridMask(ratio=0.5, prob=1.0)
    np.random.seed(3)
    out, samples = aug(imgs, ['s'])
    assert samples == ['s']
    np.random.seed(3)
    np.random.rand()
    d = np.random.randint(2, 32)
    line = min(max(int(d * 0.5 + 0.5), 1), d - 1)
    sy, sx = np.random.randint(d), np.random.randint(d)
    expected = imgs * torch.from_numpy(grid_mask(32, 88, d, line, sy, sx))
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    zeroed = out == 0
    assert zeroed.any() and (~zeroed).any()
    assert (zeroed == zeroed[0, 0, 0]).all()  # one mask for all images and channels


def test_probability_and_masked_fraction():
    """prob 0 never masks, prob 0.7 masks about 70 % of the batches; a masked image loses
    about ((d - l) / d)^2 of its pixels on average, a fifth to a third with ratio 0.5."""
    from projects.GaussianLSS.gaussianlss.data_preprocessors.grid_mask import GaussianLSSGridMask

    imgs = torch.ones(1, 1, 1, 64, 176)
    np.random.seed(0)
    never = GaussianLSSGridMask(prob=0.0)
    assert all(never(imgs)[0] is imgs for _ in range(20))
    aug = GaussianLSSGridMask(ratio=0.5, prob=0.7)
    fractions = []
    for _ in range(400):
        out, _ = aug(imgs)
        if out is not imgs:
            fractions.append(float((out == 0).float().mean()))
    assert 0.6 < len(fractions) / 400 < 0.8  # binomial sd 0.023
    assert 0.18 < float(np.mean(fractions)) < 0.35


def test_preprocessor_masks_in_training_only_and_the_official_config_uses_it():
    from mmdet3d.registry import MODELS
    from mmdet3d.utils import register_all_modules
    from mmengine.config import Config

    import projects.GaussianLSS.gaussianlss  # noqa: F401
    register_all_modules(init_default_scope=False)
    cfg = Config.fromfile(str(REPO / 'configs/detection/gaussianlss_r50_256x704_official_nus.py'))
    pre_cfg = cfg.model.data_preprocessor
    assert pre_cfg.batch_augments == [dict(type='GaussianLSSGridMask', ratio=0.5, prob=0.7)]
    pre_cfg = dict(pre_cfg, batch_augments=[dict(type='GaussianLSSGridMask', prob=1.0)])
    pre = MODELS.build(pre_cfg)
    views = [torch.full((3, 16, 40), 200.0) for _ in range(2)]
    data = dict(inputs=dict(img=[torch.stack(views)]), data_samples=None)
    np.random.seed(0)
    test = pre(dict(data), training=False)['inputs']['imgs']
    train = pre(dict(data), training=True)['inputs']['imgs']
    assert test.shape == train.shape == (1, 2, 3, 16, 40)
    assert not (test == 0).any()
    assert (train == 0).any() and torch.equal(train[train != 0], test[train != 0])


def test_bad_arguments_and_inputs_are_named():
    from projects.GaussianLSS.gaussianlss.data_preprocessors.grid_mask import GaussianLSSGridMask

    with pytest.raises(ValueError, match='ratio'):
        GaussianLSSGridMask(ratio=1.0)
    with pytest.raises(ValueError, match='prob'):
        GaussianLSSGridMask(prob=1.5)
    with pytest.raises(ValueError, match='H >= 3'):
        GaussianLSSGridMask(prob=1.0)(torch.ones(1, 3, 2, 8))
    with pytest.raises(ValueError, match='imgs'):
        GaussianLSSGridMask()(torch.ones(8))
