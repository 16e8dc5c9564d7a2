"""Faults of a training run with mmengine's Runner and the tiny configs (docs/reliability.md):
a NaN/Inf loss (stop with the iteration and the terms, or skip the step) and unreadable
samples under ``skip_bad_samples`` counted in the log from a dataloader worker."""
from __future__ import annotations

import itertools
import pickle
import re
import shutil
from pathlib import Path

import pytest
import torch
from tool_test_helpers import write_tiny_config


def _runner(cfg_path: Path, work_dir: Path, **options):
    from mmengine.config import Config
    from mmengine.runner import Runner

    cfg = Config.fromfile(str(cfg_path))
    cfg.work_dir = str(work_dir)
    # no validation, no checkpoint: the faults are in the training steps
    cfg.merge_from_dict({'train_cfg.val_interval': 100, 'default_hooks.checkpoint.interval': 100,
                         **options})
    return Runner.from_cfg(cfg)


def _nan_in(runner, iterations: set[int], term: str) -> list[dict]:
    """Make loss term ``term`` NaN in the given (0-based) training iterations; returns the
    weights seen at each loss call (after the Runner's weight initialisation)."""
    model = runner.model
    original = model.loss
    calls = itertools.count()
    weights = []

    def loss(*args, **kwargs):
        weights.append({k: v.detach().clone() for k, v in model.state_dict().items()})
        losses = original(*args, **kwargs)
        if next(calls) in iterations:
            losses[term] = losses[term] * float('nan')
        return losses

    model.loss = loss
    return weights


def _log(work_dir: Path) -> str:
    return '\n'.join(p.read_text() for p in work_dir.rglob('*.log'))


TERM = 'loss_vehicle_seg'


def test_nan_loss_stops_with_the_iteration_and_the_terms(tiny_cfg, tmp_path):
    runner = _runner(tiny_cfg, tmp_path / 'w', **{'train_cfg.max_epochs': 1})
    weights = _nan_in(runner, {0}, TERM)
    with pytest.raises(FloatingPointError) as info:
        runner.train()
    msg = str(info.value)
    assert 'non-finite loss terms' in msg and f"'{TERM}': nan" in msg
    assert 'iteration 1 (epoch 1' in msg and "'loss': nan" in msg
    assert 'default_hooks.non_finite_loss.skip_step=True' in msg
    # the step was withheld: no weight changed (a NaN step would have written NaN)
    (before, ) = weights
    after = runner.model.state_dict()
    changed = [k for k, v in before.items() if v.is_floating_point()
               and not torch.equal(v, after[k]) and 'running' not in k and 'num_batches' not in k]
    assert not changed, changed[:5]


def test_nan_loss_skip_step_goes_on_and_counts(tiny_nuscenes_root, tmp_path):
    cfg = write_tiny_config(tmp_path / 'cfg.py', tiny_nuscenes_root, epochs=1, train=3)
    work = tmp_path / 'w'
    runner = _runner(cfg, work, **{'default_hooks.non_finite_loss.skip_step': True})
    _nan_in(runner, {1}, TERM)
    runner.train()
    hook = next(h for h in runner.hooks if type(h).__name__ == 'GaussianLSSNonFiniteLossHook')
    assert hook.skipped_steps == 1
    assert all(torch.isfinite(p).all() for p in runner.model.parameters())
    log = _log(work)
    assert (f"non-finite loss terms {{'loss': nan, '{TERM}': nan}} at iteration 2 (epoch 1"
            in log) and 'the step is skipped (1 skipped in this run)' in log


def test_nan_loss_skip_step_stops_when_every_step_is_bad(tiny_nuscenes_root, tmp_path):
    cfg = write_tiny_config(tmp_path / 'cfg.py', tiny_nuscenes_root, epochs=1, train=3)
    runner = _runner(cfg, tmp_path / 'w', **{
        'default_hooks.non_finite_loss.skip_step': True,
        'default_hooks.non_finite_loss.max_consecutive_skips': 2})
    _nan_in(runner, {0, 1, 2}, TERM)
    with pytest.raises(FloatingPointError, match=r'2 steps in a row had a non-finite loss '
                       r'\(max_consecutive_skips=2\), the last at iteration 2'):
        runner.train()


def test_skip_bad_samples_counts_in_the_log_from_a_worker(tiny_nuscenes_root, tmp_path):
    root = Path(shutil.copytree(tiny_nuscenes_root, tmp_path / 'nus'))
    info = pickle.loads((root / 'nuscenes_infos_train.pkl').read_bytes())['data_list'][0]
    bad = root / 'samples' / 'CAM_FRONT' / info['images']['CAM_FRONT']['img_path']
    bad.write_bytes(b'\xff\xd8 not a JPEG \xff\xd9')
    cfg = write_tiny_config(tmp_path / 'cfg.py', root, epochs=1, train=3)
    work = tmp_path / 'w'
    # one worker process: the skip happens there, the count must reach the main process
    runner = _runner(cfg, work, **{'train_dataloader.num_workers': 1,
                                   'train_dataloader.dataset.skip_bad_samples': True})
    runner.train()
    hook = next(h for h in runner.hooks if type(h).__name__ == 'GaussianLSSSkippedSamplesHook')
    assert hook.total_skipped >= 1
    log = _log(work)
    assert (f'skip_bad_samples: {hook.total_skipped} unreadable training samples were skipped '
            f'in epoch 1 ({hook.total_skipped} in this run): sample 0 (OSError:') in log
    assert str(bad) in log


def test_without_skip_bad_samples_the_run_stops_at_the_bad_sample(tiny_nuscenes_root, tmp_path):
    root = Path(shutil.copytree(tiny_nuscenes_root, tmp_path / 'nus'))
    info = pickle.loads((root / 'nuscenes_infos_train.pkl').read_bytes())['data_list'][0]
    bad = root / 'samples' / 'CAM_FRONT' / info['images']['CAM_FRONT']['img_path']
    bad.unlink()
    cfg = write_tiny_config(tmp_path / 'cfg.py', root, epochs=1, train=1)
    runner = _runner(cfg, tmp_path / 'w')
    with pytest.raises(FileNotFoundError, match=r"sample 0 \(token .*image file of camera "
                       r"'CAM_FRONT' not found: " + re.escape(str(bad))):
        runner.train()
