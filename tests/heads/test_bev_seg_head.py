"""BEV segmentation head: the offset loss region ('all' pixels as the official loss, or
object pixels only) on hand-made targets."""
from __future__ import annotations

import pytest
import torch
from mmengine.structures import PixelData


@pytest.fixture(scope='module', autouse=True)
def _registered():
    import projects.GaussianLSS.gaussianlss  # noqa: F401  (registers the plugin)
    from mmengine.registry import init_default_scope

    init_default_scope('mmdet3d')


def _head(**kwargs):
    from mmdet3d.registry import MODELS

    cfg = dict(type='GaussianLSSBEVSegHead', in_channels=8, groups=('vehicle',))
    cfg.update(kwargs)
    return MODELS.build(cfg)


def _sample(seg, offset, vis):
    from mmdet3d.structures import Det3DDataSample

    h, w = seg.shape
    s = Det3DDataSample()
    s.set_metainfo(dict(bev_target_groups=['vehicle']))
    s.gt_bev = PixelData(seg=seg[None].float(), center=torch.zeros(1, h, w),
                         offset=offset.float(), visibility=vis[None].long())
    return s


def _case():
    """Two 3 x 4 samples: one object each, targets 0 off the objects; a visibility-1 object."""
    g = torch.Generator().manual_seed(0)
    seg = torch.zeros(2, 3, 4)
    seg[0, 0, :2] = 1  # a visible object (token 3)
    seg[1, 1:, 2:] = 1  # an object of token 1
    vis = (seg * torch.tensor([3, 1])[:, None, None]).long()
    tgt = torch.randn(2, 2, 3, 4, generator=g) * 3 * seg[:, None]
    pred = torch.randn(2, 2, 3, 4, generator=g) * 2 + 1.5
    samples = [_sample(seg[b], tgt[b], vis[b]) for b in range(2)]
    return seg, vis, tgt, pred, samples


def _offset_loss(head, pred, samples):
    preds = {'vehicle/offset': pred, 'vehicle/seg': torch.zeros(2, 1, 3, 4),
             'vehicle/center': torch.zeros(2, 1, 3, 4)}
    return float(head.loss(preds, samples)['loss_vehicle_offset'])


def test_offset_loss_over_all_pixels_by_hand():
    seg, vis, tgt, pred, samples = _case()
    err = (pred - tgt).abs()  # (2, 2, 3, 4)
    # 'all' (default): the mean of |pred - target| over every pixel and both components
    head = _head()
    assert head.offset_region == 'all'
    want_all = 0.1 * float(err.sum()) / (2 * 2 * 3 * 4)
    assert _offset_loss(head, pred, samples) == pytest.approx(want_all, rel=1e-6)
    # with visibility filtering the token-1 object's 4 pixels drop out of the mean
    keep = torch.ones(2, 3, 4, dtype=torch.bool)
    keep[1, 1:, 2:] = False
    want_vis = 0.1 * float(err.permute(1, 0, 2, 3)[:, keep].sum()) / (2 * int(keep.sum()))
    head_vis = _head(min_visibility=2)
    assert _offset_loss(head_vis, pred, samples) == pytest.approx(want_vis, rel=1e-6)
    # 'objects': the object pixels only (6, of which 2 are kept with min_visibility 2)
    obj = seg > 0
    want_obj = 0.1 * float(err.permute(1, 0, 2, 3)[:, obj].sum()) / (2 * int(obj.sum()))
    assert _offset_loss(_head(offset_region='objects'), pred, samples) == \
        pytest.approx(want_obj, rel=1e-6)
    obj_vis = obj & keep
    want_obj_vis = 0.1 * float(err.permute(1, 0, 2, 3)[:, obj_vis].sum()) / (2 * 2)
    assert _offset_loss(_head(offset_region='objects', min_visibility=2), pred, samples) == \
        pytest.approx(want_obj_vis, rel=1e-6)
    # the regions really differ on this case
    assert min(abs(want_all - want_obj), abs(want_vis - want_obj_vis)) > 0.02


def test_offset_loss_region_is_checked():
    with pytest.raises(ValueError, match='offset_region'):
        _head(offset_region='foreground')
