"""GaussianLSSRetainedGaussiansHook reads the counts the model logs with its losses (the log
variables ``train_step`` returns, what the runner hands to ``after_train_iter``): the per-epoch
record is exactly the mean of the forwards' counts (the aux the view transformer returned),
and a model that logs none (the LSS baseline) writes no line."""
from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import pytest
import torch
from tool_test_helpers import write_tiny_config

from projects.GaussianLSS.gaussianlss.engine.retained_gaussians_hook import (
    GaussianLSSRetainedGaussiansHook, batch_size, logged_counts)
from projects.GaussianLSS.gaussianlss_tools import tool_utils


def _runner(model, work_dir):
    return SimpleNamespace(model=model, work_dir=str(work_dir), epoch=0, iter=2,
                           logger=logging.getLogger('retained_gaussians_test'))


def _train_steps(cfg_path, steps: int):
    """``model.train_step`` (lr 0) on the first samples of the tiny set: the outputs and data
    batches the runner hands to the hooks, and the aux the view transformer returned."""
    from mmengine.optim import OptimWrapper

    cfg = tool_utils.load_config(cfg_path)
    torch.manual_seed(0)
    model = tool_utils.build_model(cfg)
    model.train()
    loader = tool_utils.build_loader(cfg, 'train')
    wrapper = OptimWrapper(torch.optim.SGD(model.parameters(), lr=0.0))
    auxes = []
    handle = model.view_transform.register_forward_hook(lambda m, a, out: auxes.append(out.aux))
    steps_out = []
    try:
        for i, data in zip(range(steps), loader):
            steps_out.append((data, model.train_step(data, wrapper)))
    finally:
        handle.remove()
    return model, steps_out, auxes


def test_the_hook_reports_the_logged_counts_exactly(tiny_nuscenes_root, tmp_path):
    cfg_path = write_tiny_config(tmp_path / 'glss.py', tiny_nuscenes_root, train=2)
    model, steps, auxes = _train_steps(cfg_path, 2)
    assert len(auxes) == 2
    hook = GaussianLSSRetainedGaussiansHook()
    runner = _runner(model, tmp_path)
    hook.before_train_epoch(runner)
    for i, (data, outputs) in enumerate(steps):
        assert logged_counts(outputs) == (float(auxes[i].num_gaussians_retained),
                                          float(auxes[i].num_gaussians))
        assert batch_size(data) == len(data['data_samples']) == 1
        hook.after_train_iter(runner, i, data_batch=data, outputs=outputs)
    hook.after_train_epoch(runner)
    lines = (tmp_path / 'retained_gaussians.jsonl').read_text().splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    # what the hook computed from the view transformer's aux before the counts were logged
    want_fraction = sum(a.num_gaussians_retained / a.num_gaussians for a in auxes) / 2
    want_retained = sum(float(a.num_gaussians_retained) for a in auxes) / 2
    want_total = sum(float(a.num_gaussians) for a in auxes) / 2
    assert record == dict(epoch=1, iter=2, retained_fraction=want_fraction,
                          retained_per_sample=want_retained, gaussians_per_sample=want_total,
                          iterations=2, opacity_threshold=model.view_transform.opacity_threshold)
    assert record['retained_fraction'] == pytest.approx(
        sum(a.retained_fraction for a in auxes) / 2, rel=0, abs=0)


def test_no_logged_counts_no_line(tiny_nuscenes_root, tmp_path):
    cfg_path = write_tiny_config(tmp_path / 'lss.py', tiny_nuscenes_root,
                                 base='lss_quickstart_cpu.py')
    model, steps, auxes = _train_steps(cfg_path, 1)
    (data, outputs), = steps
    assert auxes[0].num_gaussians is None and logged_counts(outputs) is None
    hook = GaussianLSSRetainedGaussiansHook()
    runner = _runner(model, tmp_path)
    hook.before_train_epoch(runner)
    hook.after_train_iter(runner, 0, data_batch=data, outputs=outputs)
    hook.after_train_iter(runner, 1, data_batch=data, outputs=None)
    hook.after_train_epoch(runner)
    assert not (tmp_path / 'retained_gaussians.jsonl').exists()
    # the counts as numbers (BEVFusion-style parse_losses returns floats) work too; a batch
    # without data samples counts as one sample
    assert logged_counts(dict(vt_num_gaussians_retained=3.0, vt_num_gaussians=4)) == (3.0, 4.0)
    assert batch_size(None) == 1 and batch_size(dict(data_samples=[0, 1, 2])) == 3
