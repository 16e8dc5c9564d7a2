"""BEV segmentation head: the offset loss region ('all' pixels as the official loss, or
object pixels only) on hand-made targets; the map towers (shared or one per layer)."""
from __future__ import annotations

import pytest
import torch
from mmengine.structures import PixelData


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


# ------------------------------------------------------------------------------ map towers
_LAYERS = ('lane', 'road_segment', 'road_divider')


def _map_samples(b=2, h=3, w=4):
    """Map targets with the packed layers in another order than the head's."""
    from mmdet3d.structures import Det3DDataSample

    g = torch.Generator().manual_seed(1)
    packed = ['road_divider', 'walkway', 'lane', 'road_segment']
    out = []
    for _ in range(b):
        s = Det3DDataSample()
        s.set_metainfo(dict(bev_map_layers=packed))
        s.gt_bev = PixelData(map=(torch.rand(len(packed), h, w, generator=g) > 0.5).float())
        out.append(s)
    return out, packed


def test_per_layer_map_towers():
    """map_towers='per_layer': one tower per layer with its own parameters, output 'map/{m}',
    the same loss keys and predictions as the shared tower, and a gradient in every tower."""
    from mmdet3d.registry import MODELS

    head = _head(groups=(), map_layers=_LAYERS, map_towers='per_layer')
    shared = _head(groups=(), map_layers=_LAYERS)
    assert shared.map_towers == 'shared' and list(shared.heads) == ['map']
    assert list(head.heads) == [f'map__{m}' for m in _LAYERS]
    ids = {id(p) for m in _LAYERS for p in head.heads[f'map__{m}'].parameters()}
    assert len(ids) == len(_LAYERS) * len(list(head.heads['map__lane'].parameters()))
    # each tower is a group tower: 3x3 conv (no bias) + BN + ReLU + 1x1 conv to one channel
    per_tower = 8 * 8 * 9 + 2 * 8 + 8 + 1
    assert sum(p.numel() for p in head.parameters()) == len(_LAYERS) * per_tower
    # the shared tower: one 3x3 block, a 1x1 conv to L channels (9 parameters per channel)
    assert sum(p.numel() for p in shared.parameters()) == per_tower + 9 * (len(_LAYERS) - 1)
    x = torch.randn(2, 8, 3, 4)
    preds = head(x)
    assert set(preds) == {f'map/{m}' for m in _LAYERS}
    assert all(v.shape == (2, 1, 3, 4) for v in preds.values())
    samples, packed = _map_samples()
    losses = head.loss(preds, samples)
    assert set(losses) == {f'loss_map_{m}' for m in _LAYERS}
    # each loss is the focal loss of its own tower's output against its own packed channel
    focal = MODELS.build(dict(type='GaussianLSSFocalLoss', loss_weight=1.0))
    tgt = torch.stack([s.gt_bev.map for s in samples])
    for m in _LAYERS:
        want = focal(preds[f'map/{m}'], tgt[:, packed.index(m)][:, None])
        assert float(losses[f'loss_map_{m}']) == pytest.approx(float(want), rel=1e-6)
    sum(losses.values()).backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name
    # one layer's loss reaches its own tower only (the others get zeros through the concat)
    head.zero_grad(set_to_none=True)
    head.loss(head(x), samples)['loss_map_road_segment'].backward()
    for m in _LAYERS:
        norm = sum(float(p.grad.abs().sum()) for p in head.heads[f'map__{m}'].parameters()
                   if p.grad is not None)
        assert (norm > 0) == (m == 'road_segment'), m
    # predictions: (L, H, W) sigmoid in map_layers order, as with the shared tower
    out = head.predict(preds)
    assert out[0].map.shape == (3, 3, 4) and out[0].map_layers == list(_LAYERS)
    torch.testing.assert_close(out[1].map[2], preds['map/road_divider'][1, 0].sigmoid())


def test_per_layer_map_towers_with_groups_and_checks():
    head = _head(map_layers=_LAYERS, map_towers='per_layer', seg_prior=0.01)
    head.init_weights()
    assert list(head.heads) == ['vehicle__seg', 'vehicle__center', 'vehicle__offset'] + [
        f'map__{m}' for m in _LAYERS]
    # the foreground prior sets the group seg/centre biases only
    prior = -torch.log(torch.tensor(99.0))
    assert float(head.heads['vehicle__seg'][-1].bias) == pytest.approx(float(prior))
    for m in _LAYERS:
        assert abs(float(head.heads[f'map__{m}'][-1].bias)) < 1.0
    with pytest.raises(ValueError, match='map_towers'):
        _head(map_layers=_LAYERS, map_towers='separate')


def _two_group_sample(seg, vis):
    """One 3 x 4 sample with the groups ('vehicle', 'pedestrian') sharing one object mask."""
    from mmdet3d.structures import Det3DDataSample

    h, w = seg.shape
    s = Det3DDataSample()
    s.set_metainfo(dict(bev_target_groups=['vehicle', 'pedestrian']))
    s.gt_bev = PixelData(seg=torch.stack([seg, seg]).float(), center=torch.zeros(2, h, w),
                         offset=torch.zeros(4, h, w), visibility=torch.stack([vis, vis]).long())
    return s


def test_min_visibility_per_group_filters_only_the_named_group():
    """min_visibility={'pedestrian': 2}: the pedestrian losses ignore the pixels of a
    visibility-1 object and the vehicle losses keep them, exactly as a head with
    min_visibility=2 and one with 0 do for each group."""
    seg = torch.zeros(3, 4)
    seg[0, :2] = 1  # token 3: counts everywhere
    seg[2, 1:] = 1  # token 1: ignored where filtered
    vis = (seg * torch.tensor([3, 0, 1])[:, None]).long()
    sample = _two_group_sample(seg, vis)
    g = torch.Generator().manual_seed(1)
    preds = {f'{grp}/{t}': torch.randn(1, 2 if t == 'offset' else 1, 3, 4, generator=g)
             for grp in ('vehicle', 'pedestrian') for t in ('seg', 'center', 'offset')}
    groups = ('vehicle', 'pedestrian')
    mixed = _head(groups=groups, min_visibility={'pedestrian': 2}).loss(preds, [sample])
    none = _head(groups=groups, min_visibility=0).loss(preds, [sample])
    both = _head(groups=groups, min_visibility=2).loss(preds, [sample])
    for task in ('seg', 'center', 'offset'):
        key_v, key_p = f'loss_vehicle_{task}', f'loss_pedestrian_{task}'
        assert float(mixed[key_v]) == pytest.approx(float(none[key_v]), rel=1e-6)
        assert float(mixed[key_p]) == pytest.approx(float(both[key_p]), rel=1e-6)
        assert float(both[key_p]) != pytest.approx(float(none[key_p]), rel=1e-3)


def test_min_visibility_is_checked():
    with pytest.raises(ValueError, match="min_visibility names group 'pedestrians'"):
        _head(groups=('vehicle', 'pedestrian'), min_visibility={'pedestrians': 2})
    with pytest.raises(ValueError, match=r"min_visibility\['pedestrian'\] must be an int 0..4"):
        _head(groups=('vehicle', 'pedestrian'), min_visibility={'pedestrian': 5})
    with pytest.raises(ValueError, match='must be an int 0..4'):
        _head(min_visibility=True)
