"""GaussianLSSTimmBackbone with the authors' EfficientNet-B4 settings, and where its weights
come from (timm's pretrained weights, a local file, or random on purpose)."""
from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
EFFB4 = REPO / 'configs' / '_base_' / 'models' / 'gaussianlss_effb4.py'


def _backbone(**overrides):
    from mmdet3d.registry import MODELS

    cfg = copy.deepcopy(Config.fromfile(str(EFFB4)).model.img_backbone)
    cfg.update(overrides)
    return MODELS.build(cfg)


def test_config_backbone_has_the_authors_layer_settings():
    from projects.GaussianLSS.gaussianlss.backbones.timm_backbone import StaticSamePadConv2d

    backbone = _backbone(pretrained=False)
    model = backbone.model
    assert [len(stage) for stage in model.blocks] == [2, 4, 4, 6, 6]  # blocks 0-21
    assert sum(p.numel() for p in backbone.parameters()) == 3_635_984
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and all(m.eps == 1e-3 and m.momentum == 0.01 for m in bns)
    # drop-connect 0.2 * idx / 22 over the kept blocks, on the blocks with a skip connection
    rates = {}
    idx = 0
    for stage in model.blocks:
        for block in stage:
            if getattr(block, 'has_skip', False):
                rates[idx] = block.drop_path.drop_prob
            idx += 1
    assert len(rates) == 17
    for i, rate in rates.items():
        assert rate == pytest.approx(0.2 * i / 22, abs=1e-9)
    # TensorFlow "same" padding as for a 380 x 380 input: the stride-2 convs
    pads = {name: m.static_padding for name, m in model.named_modules()
            if isinstance(m, StaticSamePadConv2d)}
    assert pads == {'conv_stem': (0, 1, 0, 1), 'blocks.1.0.conv_dw': (0, 1, 0, 1),
                    'blocks.2.0.conv_dw': (2, 2, 2, 2),  # 95 x 95 at 380: not (1, 2)
                    'blocks.3.0.conv_dw': (0, 1, 0, 1)}
    feats = backbone(torch.zeros(1, 3, 224, 480))
    assert [tuple(f.shape[1:]) for f in feats] == [(56, 28, 60), (160, 14, 30)]


def test_same_padding_input_size_needs_a_same_padded_model():
    from mmdet3d.registry import MODELS

    with pytest.raises(ValueError, match='same_padding_input_size is for models with "same"'):
        MODELS.build(dict(type='GaussianLSSTimmBackbone', model_name='regnetx_002',
                          out_indices=(2, 3), same_padding_input_size=380))


def test_pretrained_weights_are_loaded_by_init_weights_not_by_the_build(tmp_path):
    """timm's pretrained path, pointed at a local file: building reads nothing, init_weights
    loads every tensor of the kept blocks."""
    import timm

    torch.manual_seed(1)
    full = timm.create_model('tf_efficientnet_b4', bn_momentum=0.01)
    with torch.no_grad():
        for p in full.parameters():
            p.add_(0.5)
    weights = tmp_path / 'tf_efficientnet_b4.pth'
    torch.save(full.state_dict(), weights)
    backbone = _backbone(pretrained_cfg_overlay=dict(file=str(weights)))
    stem = backbone.model.conv_stem.weight
    assert not torch.equal(stem, full.conv_stem.weight)
    backbone.init_weights()
    assert torch.equal(backbone.model.conv_stem.weight, full.conv_stem.weight)
    own = backbone.model.state_dict()
    assert all(torch.equal(v, full.state_dict()[k]) for k, v in own.items())


def test_missing_pretrained_weights_say_how_to_get_them(tmp_path):
    backbone = _backbone(pretrained_cfg_overlay=dict(file=str(tmp_path / 'absent.pth')))
    with pytest.raises(RuntimeError) as err:
        backbone.init_weights()
    msg = str(err.value)
    assert "pretrained weights of timm 'tf_efficientnet_b4.aa_in1k' could not be loaded" in msg
    assert "timm.create_model('tf_efficientnet_b4.aa_in1k', pretrained=True)" in msg
    assert 'model.img_backbone.checkpoint=PATH' in msg
    assert 'model.img_backbone.pretrained=False' in msg
    with pytest.raises(FileNotFoundError, match='checkpoint .*absent.pth not found'):
        _backbone(checkpoint=str(tmp_path / 'absent.pth')).init_weights()


def test_init_weights_asks_timm_for_the_tagged_weights(monkeypatch):
    """The pretrained config ``init_weights`` hands timm's loader is the ``aa_in1k`` one (the
    authors' AutoAugment weights); without the tag timm would pick Noisy-Student. The loader is
    replaced, so nothing is downloaded."""
    import timm.models._builder as builder

    seen = []

    def fake_load(model, pretrained_cfg=None, **kwargs):
        seen.append(pretrained_cfg)
        raise OSError('no download in tests')

    monkeypatch.setattr(builder, 'load_pretrained', fake_load)
    backbone = _backbone()
    assert backbone.pretrained_tag == 'aa_in1k'
    with pytest.raises(RuntimeError, match='no download in tests'):
        backbone.init_weights()
    assert [c['tag'] for c in seen] == ['aa_in1k']
    seen.clear()
    untagged = _backbone(model_name='tf_efficientnet_b4')
    assert untagged.pretrained_tag == 'ns_jft_in1k'  # timm 1.0's default: not the authors'
    with pytest.raises(RuntimeError):
        untagged.init_weights()
    assert [c['tag'] for c in seen] == ['ns_jft_in1k']


def test_unknown_pretrained_tag_is_refused():
    with pytest.raises(ValueError, match="no pretrained tag 'aa_in21k' for 'tf_efficientnet_b4'"):
        _backbone(model_name='tf_efficientnet_b4.aa_in21k')


def test_random_init_on_purpose_reads_nothing(tmp_path):
    backbone = _backbone(pretrained=False, pretrained_cfg_overlay=dict(
        file=str(tmp_path / 'absent.pth')))
    backbone.init_weights()  # no error: nothing is read


def test_gaussianlss_pretrained_init_loads_a_prefix_and_explains_a_missing_file(tmp_path):
    from mmdet3d.registry import MODELS

    def resnet(init_cfg):
        return MODELS.build(dict(type='mmdet.ResNet', depth=18, num_stages=3,
                                 strides=(1, 2, 2), dilations=(1, 1, 1), out_indices=(1, 2),
                                 init_cfg=init_cfg))

    torch.manual_seed(0)
    source = resnet(None)
    path = tmp_path / 'detector.pth'
    torch.save(dict(state_dict={**{'backbone.' + k: v for k, v in source.state_dict().items()},
                                'roi_head.fc.weight': torch.zeros(2)}), path)
    target = resnet(dict(type='GaussianLSSPretrained', checkpoint=str(path), prefix='backbone.'))
    target.init_weights()
    assert all(torch.equal(v, source.state_dict()[k]) for k, v in target.state_dict().items())
    missing = resnet(dict(type='GaussianLSSPretrained', checkpoint=str(tmp_path / 'no.pth'),
                          prefix='backbone.', hint='get it from the model zoo'))
    with pytest.raises(RuntimeError) as err:
        missing.init_weights()
    msg = str(err.value)
    assert "pretrained weights of ResNet under the prefix 'backbone.'" in msg
    assert 'no.pth' in msg and 'get it from the model zoo' in msg
    assert 'init_cfg=None' in msg
