"""The view-transformer contract: ``forward(img_feats, cameras) -> ViewTransformResult(bev,
aux)`` for both transformers, BEVFusion's eight-argument call only through the adapter
``forward_bevfusion`` (the BEV alone), and nothing of a forward kept on a module (the
transformers' nor the models')."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from vt_helpers import NET_SIZE, cams, make_metas, stack_meta

from projects.GaussianLSS.gaussianlss.structures import ViewTransformAux, ViewTransformResult
from projects.GaussianLSS.gaussianlss.view_transforms import (GaussianLSSTransform,
                                                              LSSBaselineTransform)

REPO = Path(__file__).resolve().parents[2]
SMALL = dict(mid_channels=16, num_res_blocks=1, image_size=NET_SIZE)
TRANSFORMS = {'GaussianLSSTransform': GaussianLSSTransform,
              'LSSBaselineTransform': LSSBaselineTransform}


def _state(module: torch.nn.Module) -> dict[str, set[str]]:
    """The attribute names of every submodule (what a forward could leave behind)."""
    return {name: set(vars(m)) for name, m in module.named_modules()}


@pytest.mark.parametrize('name', sorted(TRANSFORMS))
def test_forward_returns_the_typed_result_and_keeps_nothing(name):
    metas = make_metas(2, 3, img_aug='random', bev_aug=True)
    m = TRANSFORMS[name](8, 5, bev_scales=(20, 40), **SMALL)
    x = torch.randn(2, 3, 8, 4, 8, requires_grad=True)
    before = _state(m)
    result = m(x, cams(metas))
    assert isinstance(result, ViewTransformResult) and result._fields == ('bev', 'aux')
    bev, aux = result  # a NamedTuple: unpacks
    assert bev is result.bev and aux is result.aux
    assert isinstance(bev, torch.Tensor) and bev.shape == (2, 5, 40, 40)
    assert isinstance(aux, ViewTransformAux)
    assert aux.depth.shape == (2, 3, 64, 4, 8) and aux.depth_mean.shape == (2, 3, 4, 8)
    # the depth logits keep their graph (the depth loss trains through them), the rest not
    assert aux.depth_logits.shape == (2, 3, 64, 4, 8) and aux.depth_logits.requires_grad
    assert not any(v.requires_grad for k, v in vars(aux).items()
                   if isinstance(v, torch.Tensor) and k != 'depth_logits')
    aux.depth_logits.square().mean().backward()
    assert x.grad is not None and bool(x.grad.abs().sum() > 0)
    # nothing of the forward stays on the module
    assert _state(m) == before
    assert not any(hasattr(sub, 'last' + '_aux') for sub in m.modules())
    # BEVFusion's eight-argument call: the same BEV alone, through the adapter
    with torch.no_grad():
        f64 = [stack_meta(metas, key, torch.float64)
               for key in ('lidar2img', 'img_aug_matrix', 'lidar_aug_matrix')]
        m.eval()
        ref = m(x, cams(metas)).bev
        bev_bf = m(x, None, f64[0], None, None, f64[1], f64[2], metas)
        assert torch.equal(m.forward_bevfusion(x, None, f64[0], None, None, f64[1], f64[2],
                                               metas), bev_bf)
    assert isinstance(bev_bf, torch.Tensor) and torch.equal(bev_bf, ref)
    assert _state(m) == before


def test_gaussianlss_aux_has_the_counts():
    metas = make_metas(1, 2)
    m = GaussianLSSTransform(4, 2, bev_scales=(20, ), **SMALL)
    _, aux = m(torch.randn(1, 2, 4, 4, 8), cams(metas))
    assert aux.num_gaussians == 2 * 4 * 8
    assert 0 <= aux.num_gaussians_retained <= aux.num_gaussians
    assert aux.num_gaussians_retained_per_sample.tolist() == [aux.num_gaussians_retained]
    assert aux.opacity.shape == aux.depth_var.shape == (1, 2, 4, 8)
    logged = aux.log_values('cpu')
    assert set(logged) == {'vt_retained_fraction', 'vt_num_gaussians_retained',
                           'vt_num_gaussians'}
    assert float(logged['vt_num_gaussians']) == aux.num_gaussians
    assert float(logged['vt_num_gaussians_retained']) == aux.num_gaussians_retained
    # LSS reports no Gaussians: nothing to log
    lss = LSSBaselineTransform(4, 2, bev_scales=(20, ), **SMALL)
    _, lss_aux = lss(torch.randn(1, 2, 4, 4, 8), cams(metas))
    assert lss_aux.log_values('cpu') == {} and lss_aux.num_points == 2 * 64 * 4 * 8


@pytest.mark.parametrize('view_transform', sorted(TRANSFORMS))
def test_models_hand_the_aux_on_and_keep_nothing(tiny_nuscenes_root, view_transform):
    """The detector's loss has the depth loss and the logged counts of the forward's aux,
    ``predict_with_aux`` returns the aux, and no module of the model gains an attribute."""
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate

    cfg = Config.fromfile(str(REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'))
    for split in ('train', 'val', 'test'):
        cfg[f'{split}_dataloader'].dataset.data_root = str(tiny_nuscenes_root) + '/'
    cfg.model.view_transform.type = view_transform
    model = MODELS.build(cfg.model)
    model.init_weights()
    sample = DATASETS.build(cfg.train_dataloader.dataset)[0]
    model.train()
    batch = model.data_preprocessor(pseudo_collate([sample]), training=True)
    before = _state(model)
    losses = model(**batch, mode='loss')
    assert 'loss_depth' in losses and losses['loss_depth'].requires_grad
    if view_transform == 'GaussianLSSTransform':
        assert {'vt_retained_fraction', 'vt_num_gaussians_retained',
                'vt_num_gaussians'} <= set(losses)
    else:
        assert not any(k.startswith('vt_') for k in losses)
    assert _state(model) == before
    model.eval()
    batch = model.data_preprocessor(pseudo_collate([sample]), training=False)
    with torch.no_grad():
        samples, aux = model.predict_with_aux(batch['inputs'], batch['data_samples'])
    assert len(samples) == 1 and 'pred_instances_3d' in samples[0]
    assert isinstance(aux, ViewTransformAux) and aux.depth.shape[:2] == (1, 6)
    assert _state(model) == before
    assert not any(hasattr(sub, 'last' + '_aux') for sub in model.modules())
