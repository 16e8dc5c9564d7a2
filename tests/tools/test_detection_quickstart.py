"""tools/detection_quickstart.py: the quickstart detectors at one budget, NDS/mAP table."""
from __future__ import annotations

import json

import pytest


def test_detectors_train_the_same_iterations_and_report_devkit_metrics(tiny_nuscenes_root,
                                                                       tmp_path, capsys):
    from tools import detection_quickstart as dq

    work = tmp_path / 'dq'
    summary = dq.main(['--data-root', str(tiny_nuscenes_root), '--work-dir', str(work),
                       '--epochs', '1', '--detectors', 'official', 'bevformer'])
    results = summary['results']
    assert list(results) == ['official', 'bevformer']
    # 3 mini_train keyframes at batch 2: 2 iterations an epoch, for both
    assert [r['iterations'] for r in results.values()] == [2, 2]
    for name, r in results.items():
        assert 0.0 <= r['nds'] <= 1.0 and 0.0 <= r['map'] <= 1.0, name
        assert r['metrics'][dq.NDS_KEY] == r['nds']
        sub = work / name / 'results' / 'pred_instances_3d' / 'results_nusc.json'
        assert sub.is_file(), sub  # the submission lands in the detector's own folder
        assert (work / name / 'config.py').is_file()
    assert results['official']['config'] == 'configs/quickstart/official_quickstart_cpu.py'
    assert json.loads((work / 'results.json').read_text())['results']['official']['nds'] == \
        results['official']['nds']
    table = capsys.readouterr().out
    assert '| official | `configs/quickstart/official_quickstart_cpu.py` |' in table
    assert '| bevformer |' in table


def test_bad_arguments_stop_before_any_work(tmp_path):
    from tools import detection_quickstart as dq

    with pytest.raises(SystemExit):
        dq.parse_args(['--epochs', '0'])
    with pytest.raises(SystemExit):
        dq.parse_args(['--detectors', 'centerpoint'])
    cbgs = 'configs/quickstart/bevdet_cbgs_quickstart_cpu.py'
    with pytest.raises(SystemExit):  # --config replaces one detector's config
        dq.parse_args(['--config', cbgs])
    with pytest.raises(SystemExit):
        dq.parse_args(['--detectors', 'bevdet', '--config', str(tmp_path / 'missing.py')])


def test_each_detector_trains_its_configs_schedule_unless_told():
    """Without --epochs each detector trains its config's schedule: 40 epochs (3,200
    iterations on mini_train) for the three, 10 of the CBGS variant's longer epochs."""
    from tools import detection_quickstart as dq

    assert dq.parse_args([]).epochs is None
    data, work = dq.REPO_ROOT / 'data', dq.REPO_ROOT / 'work_dirs'
    configs = {**dq.DETECTORS,
               'cbgs': dq.REPO_ROOT / 'configs/quickstart/bevdet_cbgs_quickstart_cpu.py'}
    for name, path in configs.items():
        cfg = dq.load_cfg(path, data, work)
        epochs = 10 if name == 'cbgs' else 40
        assert cfg.train_cfg.max_epochs == epochs, name
        assert cfg.default_hooks.checkpoint.interval == epochs, name
        cosine = [s for s in cfg.param_scheduler if s.type == 'CosineAnnealingLR']
        assert [(s.T_max, s.end) for s in cosine] == [(epochs, epochs)], name


def test_train_on_eval_trains_on_the_evaluation_frames(tiny_nuscenes_root, tmp_path, capsys):
    from mmengine.config import Config

    from tools import detection_quickstart as dq

    work = tmp_path / 'mem'
    summary = dq.main(['--data-root', str(tiny_nuscenes_root), '--work-dir', str(work),
                       '--epochs', '1', '--detectors', 'bevdet', '--train-on-eval'])
    cfg = Config.fromfile(str(work / 'bevdet' / 'config.py'))
    assert cfg.train_dataloader.dataset.ann_file == cfg.test_dataloader.dataset.ann_file
    assert cfg.train_dataloader.dataset.ann_file.endswith('nuscenes_infos_val.pkl')
    assert summary['train_on_eval'] is True
    assert '| bevdet |' in capsys.readouterr().out


def test_another_config_through_a_dataset_wrapper(tiny_nuscenes_root, tmp_path, capsys):
    """--config trains the CBGS variant in the place of bevdet; --train-on-eval reaches the
    frames inside the wrapper."""
    from mmengine.config import Config

    from tools import detection_quickstart as dq

    work = tmp_path / 'cbgs'
    summary = dq.main(['--data-root', str(tiny_nuscenes_root), '--work-dir', str(work),
                       '--epochs', '1', '--detectors', 'bevdet', '--train-on-eval',
                       '--config', 'configs/quickstart/bevdet_cbgs_quickstart_cpu.py'])
    cfg = Config.fromfile(str(work / 'bevdet' / 'config.py'))
    assert cfg.train_dataloader.dataset.type == 'GaussianLSSCBGSDataset'
    assert cfg.train_dataloader.dataset.dataset.ann_file.endswith('nuscenes_infos_val.pkl')
    result = summary['results']['bevdet']
    assert result['config'] == 'configs/quickstart/bevdet_cbgs_quickstart_cpu.py'
    assert '| bevdet | `configs/quickstart/bevdet_cbgs_quickstart_cpu.py` |' in \
        capsys.readouterr().out


def test_an_ema_config_is_scored_on_its_averaged_weights(tiny_nuscenes_root, tmp_path):
    """With mmengine's EMAHook the in-process evaluation sees the averaged weights, those of
    the checkpoint's ``state_dict`` (what tools/test.py scores), not the raw ones. With
    ``Runner.test`` after ``train`` it saw the raw ones: its second ``before_run`` rebuilt the
    average from them."""
    import torch
    from mmengine.hooks import Hook
    from mmengine.registry import HOOKS

    from tools import detection_quickstart as dq

    seen = {}

    @HOOKS.register_module(name='_RecordTestWeights', force=True)
    class _RecordTestWeights(Hook):
        def before_test_epoch(self, runner) -> None:  # after EMAHook's swap (lower priority)
            seen.update({k: v.detach().clone() for k, v in runner.model.state_dict().items()})

    config = tmp_path / 'bevdet_ema.py'
    config.write_text(
        f"_base_ = ['{dq.DETECTORS['bevdet']}']\n"
        "custom_hooks = [dict(type='EMAHook', ema_type='ExponentialMovingAverage',\n"
        "                     momentum=0.5, update_buffers=True, priority=49),\n"
        "                dict(type='_RecordTestWeights', priority='LOWEST')]\n")
    work = tmp_path / 'ema'
    dq.main(['--data-root', str(tiny_nuscenes_root), '--work-dir', str(work), '--epochs', '1',
             '--detectors', 'bevdet', '--config', str(config)])
    ckpt = torch.load(work / 'bevdet' / 'epoch_1.pth', map_location='cpu')
    averaged, raw = ckpt['state_dict'], ckpt['ema_state_dict']
    weights = [k for k, v in averaged.items() if v.is_floating_point() and 'weight' in k]
    assert weights and set(weights) <= set(seen)
    for k in weights:
        assert torch.equal(seen[k], averaged[k]), k
    # two iterations at momentum 0.5: the average differs from the last weights
    assert any(not torch.equal(seen[k], raw['module.' + k]) for k in weights)
