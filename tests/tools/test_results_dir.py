"""The detection submission (NuScenesMetric's ``jsonfile_prefix``) follows the run's work dir
under any runner: the configs leave the prefix unset and the default runtime's
``GaussianLSSResultsDirHook`` fills it from ``runner.work_dir``."""
from __future__ import annotations

import glob
import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import pytest
from mmengine.config import Config

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'
# configs/bevfusion/ inherit mmdetection3d's BEVFusion config (MMDET3D_ROOT): loaded, with
# their results_dir hook, by tests/detectors/test_bevfusion_camera.py when upstream is present
CONFIGS = sorted(p for p in glob.glob(str(REPO / 'configs' / '**' / '*.py'), recursive=True)
                 if '_base_' not in p and '/bevfusion/' not in p)


def _evaluators(cfg) -> list:
    out = []
    for key in ('val_evaluator', 'test_evaluator'):
        ev = cfg.get(key)
        out += list(ev) if isinstance(ev, (list, tuple)) else [ev] if ev else []
    return out


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: Path(p).stem)
def test_configs_leave_the_prefix_to_the_hook(path):
    cfg = Config.fromfile(path)
    assert cfg.default_hooks.results_dir == dict(type='GaussianLSSResultsDirHook')
    for ev in _evaluators(cfg):
        assert ev.get('jsonfile_prefix') is None, f'{path}: {ev.type} sets jsonfile_prefix'


class _Metric:
    def __init__(self, prefix):
        self.jsonfile_prefix = prefix


def _runner(work_dir, val_metrics=None, test_metrics=None):
    def loop(metrics):
        return None if metrics is None else SimpleNamespace(
            evaluator=SimpleNamespace(metrics=metrics))
    return SimpleNamespace(work_dir=str(work_dir), val_loop=loop(val_metrics),
                           test_loop=loop(test_metrics))


def test_hook_fills_unset_prefixes_and_keeps_set_ones(tmp_path):
    from projects.GaussianLSS.gaussianlss.engine import GaussianLSSResultsDirHook

    unset, mine, no_prefix = _Metric(None), _Metric('/data/submissions/mine'), object()
    val_unset = _Metric(None)
    runner = _runner(tmp_path, val_metrics=[val_unset], test_metrics=[unset, mine, no_prefix])
    hook = GaussianLSSResultsDirHook()
    hook.before_test(runner)
    assert unset.jsonfile_prefix == str(tmp_path / 'results')
    assert mine.jsonfile_prefix == '/data/submissions/mine'
    assert not hasattr(no_prefix, 'jsonfile_prefix')
    assert val_unset.jsonfile_prefix is None  # the test loop's metrics only
    hook.before_val(runner)
    assert val_unset.jsonfile_prefix == str(tmp_path / 'results')
    # a run without a val loop (val_cfg None) has nothing to fill
    GaussianLSSResultsDirHook('sub').before_val(_runner(tmp_path))
    with pytest.raises(ValueError, match='subdir'):
        GaussianLSSResultsDirHook('')


@pytest.mark.slow  # ~40 s on 2 busy cores (runner set-up, numba JIT, devkit evaluation)
def test_upstream_style_runner_writes_the_submission_under_its_work_dir(tiny_nuscenes_root,
                                                                        tmp_path):
    """As mmdet3d's tools/test.py builds it: Config.fromfile, work_dir set, Runner.from_cfg."""
    from mmengine.runner import Runner

    root = str(tiny_nuscenes_root) + '/'
    cfg = Config.fromfile(str(CONFIG))
    for split in ('train', 'val', 'test'):
        cfg.merge_from_dict({f'{split}_dataloader.dataset.data_root': root,
                             f'{split}_dataloader.num_workers': 0,
                             f'{split}_dataloader.persistent_workers': False})
    for ev in ('val_evaluator', 'test_evaluator'):
        cfg.merge_from_dict({f'{ev}.data_root': root,
                             f'{ev}.ann_file': root + 'nuscenes_infos_val.pkl'})
    cfg.work_dir = str(tmp_path / 'work')
    metrics = Runner.from_cfg(cfg).test()  # random initialisation: only the files matter
    assert 'NuScenes metric/pred_instances_3d_NuScenes/NDS' in metrics
    sub = tmp_path / 'work' / 'results' / 'pred_instances_3d' / 'results_nusc.json'
    assert sub.is_file()
    with open(tiny_nuscenes_root / 'nuscenes_infos_val.pkl', 'rb') as f:
        tokens = {info['token'] for info in pickle.load(f)['data_list']}
    assert set(json.loads(sub.read_text())['results']) == tokens
