"""Mixed precision: a training step of the segmentor and of the three detectors under CPU
autocast (bfloat16), the CPU stand-in for the fp16 autocast the authors' detector trains with.

mmengine 0.10.7's ``AmpOptimWrapper`` refuses to build without a GPU / NPU / MLU / MUSA, so the
step uses the context it would enter, ``mmengine.runner.amp.autocast`` (``torch.autocast``
with ``device_type='cpu'``), around the loss, and the backward outside it, as the wrapper
does. Each model is the quickstart config, randomly initialised, on two samples of the tiny
synthetic nuScenes set. Asserted: the view transformer really receives bfloat16 features
(autocast is on), every loss and every gradient is finite, and gradients reach the view
transformer's parameters through the splatting op (which runs in float32 under autocast:
its Autocast kernel, tests/ops/test_rasterize_bev_gaussians.py).
"""
from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / 'configs' / 'quickstart'

MODELS_UNDER_TEST = [
    pytest.param('gaussianlss_quickstart_cpu.py', 'GaussianLSSTransform', id='segmentor'),
    pytest.param('bevdet_quickstart_cpu.py', 'GaussianLSSTransform', id='bevdet'),
    pytest.param('bevformer_quickstart_cpu.py', 'GaussianLSSTransform', id='bevformer'),
    # the authors' detector structure (sparse query head on the GaussianLSS BEV)
    pytest.param('official_quickstart_cpu.py', 'GaussianLSSTransform', id='official'),
]


def _model_and_batch(config: str, root: Path):
    from mmdet3d.registry import DATASETS, MODELS
    from mmengine.config import Config
    from mmengine.dataset import pseudo_collate

    from projects.GaussianLSS.gaussianlss_tools.tool_utils import set_data_root

    cfg = Config.fromfile(str(QUICKSTART / config))
    set_data_root(cfg, str(root))
    torch.manual_seed(0)
    model = MODELS.build(cfg.model)
    model.init_weights()
    model.train()
    dataset = DATASETS.build(copy.deepcopy(cfg.train_dataloader.dataset))
    data = model.data_preprocessor(pseudo_collate([dataset[i] for i in range(2)]),
                                   training=True)
    return model, data


def _cpu_runs_bfloat16_convolutions() -> str | None:
    """None, or why this CPU cannot: torch 2.1 runs CPU bfloat16 convolutions through oneDNN,
    which has bfloat16 kernels for AVX-512 (and AMX) only; an AVX2-only CPU (or
    ``ONEDNN_MAX_CPU_ISA=AVX2``) fails with "could not create a primitive descriptor"."""
    from mmengine.runner.amp import autocast

    try:
        with autocast(device_type='cpu', dtype=torch.bfloat16):
            torch.nn.Conv2d(3, 4, 3)(torch.randn(1, 3, 8, 8))
    except RuntimeError as err:
        return f'this CPU has no bfloat16 convolution (oneDNN needs AVX-512): {err}'
    return None


@pytest.mark.parametrize('config,view_transform', MODELS_UNDER_TEST)
def test_training_step_under_bfloat16_autocast(tiny_nuscenes_root, config, view_transform):
    from mmengine.runner.amp import autocast

    reason = _cpu_runs_bfloat16_convolutions()
    if reason:
        pytest.skip(reason)
    model, data = _model_and_batch(config, tiny_nuscenes_root)
    vt = model.view_transform
    assert type(vt).__name__ == view_transform
    seen = {}

    def record(module, args, kwargs, output):
        feats = args[0] if args else kwargs['img_feats']
        seen['features'] = (feats[0] if isinstance(feats, (list, tuple)) else feats).dtype

    hook = vt.register_forward_hook(record, with_kwargs=True)
    try:
        with autocast(device_type='cpu', dtype=torch.bfloat16):
            losses = model(**data, mode='loss')
    finally:
        hook.remove()
    assert seen['features'] == torch.bfloat16, seen  # autocast really was on
    loss, log_vars = model.parse_losses(losses)
    assert torch.isfinite(loss), log_vars
    assert all(torch.isfinite(torch.as_tensor(v)) for v in log_vars.values()), log_vars
    loss.backward()

    bad = [n for n, p in model.named_parameters()
           if p.grad is not None and not torch.isfinite(p.grad).all()]
    assert not bad, bad[:5]
    vt_grads = [p.grad for p in vt.parameters() if p.requires_grad and p.grad is not None]
    assert vt_grads and any(g.abs().sum() > 0 for g in vt_grads), \
        'no gradient reached the view transformer'
    # the opacity branch is only reached through the splatting op's opacity gradient
    opacity = [p.grad for p in vt.opacity_branch.parameters() if p.grad is not None]
    assert opacity and any(g.abs().sum() > 0 for g in opacity)
