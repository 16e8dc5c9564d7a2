"""tools/analysis_tools/quickstart_ablation.py: every setting is the quickstart with its one change,
the table's statistics, and a two-run grid end to end on tiny worlds."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from tools import quickstart
from tools.analysis_tools import quickstart_ablation as qa

#: what each setting must change in the built view transform (attribute: value) or epochs
EXPECTED = {
    'gaussianlss': {},
    'lss': {},
    'sum_blend': dict(blend='sum'),
    'single_scale': dict(bev_sizes=((96, 96), )),
    'lss_3_scales': dict(bev_sizes=((24, 24), (48, 48), (96, 96))),
    'opacity_thr_0': dict(opacity_threshold=0.0),
    'opacity_prior_0.1': dict(opacity_prior=0.1),
    'k_1': dict(error_tolerance=1.0),
    'k_2': dict(error_tolerance=2.0),
    'bins_64': dict(num_depth_bins=64),
    'gaussianlss_2x': {},
    'lss_2x': {},
}


def test_every_setting_builds_the_quickstart_model_with_its_change(tmp_path):
    from mmdet3d.registry import MODELS

    assert set(EXPECTED) == set(qa.SETTINGS)
    args = qa.parse_args(['--work-root', str(tmp_path / 'w'), '--data-prefix',
                          str(tmp_path / 'nus')])
    for name, setting in qa.SETTINGS.items():
        qs_args = quickstart.parse_args(qa.quickstart_args(name, 2, args))
        assert qs_args.seed == 2 and qs_args.data_root == str(tmp_path / 'nus_seed2')
        assert qs_args.work_dir == str(tmp_path / 'w' / name / 'seed2')
        assert qs_args.view_transform == setting.view_transform
        cfg = quickstart.build_cfg(qs_args, Path(qs_args.data_root), Path(qs_args.work_dir))
        assert cfg.train_cfg.max_epochs == 16 * setting.epochs_factor, name
        vt = MODELS.build(cfg.model).view_transform
        assert type(vt).__name__ == setting.view_transform, name
        for attr, value in EXPECTED[name].items():
            assert getattr(vt, attr) == value, (name, attr)
    # seed 0 is the quickstart's own world
    assert qa.quickstart_args('lss', 0, args)[1] == str(tmp_path / 'nus')


def _run(setting, seed, iou, cov=0.5, cpu='Xeon'):
    return dict(setting=setting, seed=seed, view_transform='x', epochs=16, iou=iou,
                iou_max=iou, abs_rel=2.0, coverage_k1=cov, ause=0.7, rmse=10.0,
                retained_fraction=1.0, train_min=10.0, load_average=[1.0, 1.0, 1.0], cpu=cpu,
                cpu_capability='AVX512', commit='abc', command='c', started='t')


def test_merge_replaces_a_rerun_and_the_table_has_mean_and_range():
    recorded = [_run('lss', 0, 0.40), _run('gaussianlss', 1, 0.30), _run('gaussianlss', 0, 0.1)]
    runs = qa.merge(recorded, [_run('gaussianlss', 0, 0.36)])
    assert [(r['setting'], r['seed'], r['iou']) for r in runs] == [
        ('gaussianlss', 0, 0.36), ('gaussianlss', 1, 0.30), ('lss', 0, 0.40)]
    rows = {r['setting']: r for r in qa.summarise(runs)}
    assert rows['gaussianlss']['seeds'] == [0, 1]
    assert rows['gaussianlss']['iou'] == pytest.approx((0.33, 0.30, 0.36))
    assert rows['lss']['iou'] == (0.40, 0.40, 0.40)
    # against gaussianlss on the same seed only (seed 0: 0.40 - 0.36)
    assert rows['lss']['iou_delta'] == pytest.approx((0.04, 0.04, 0.04))
    assert rows['lss']['paired_seeds'] == 1 and rows['gaussianlss']['iou_delta'] is None
    md = qa.markdown(runs, [('lss', 1)])
    assert '| gaussianlss | 0 1 | 0.3300 [0.3000, 0.3600] | - |' in md
    assert '| lss | 0 | 0.4000 | +0.0400 (n=1) |' in md
    assert 'Not run yet' in md and 'lss/seed1' in md


def test_side_by_side_differences_pair_only_the_seeds_both_have():
    runs = [_run('gaussianlss', 0, 0.30), _run('gaussianlss', 1, 0.50), _run('gaussianlss', 2, 0.2),
            _run('lss', 0, 0.40), _run('lss', 1, 0.45), _run('lss_2x', 2, 0.9)]
    assert {a for a, _, _ in qa.COMPARISONS} | {b for _, b, _ in qa.COMPARISONS} <= set(
        qa.SETTINGS)
    rows = {(p['a'], p['b']): p for p in qa.paired_differences(runs)}
    glss_lss = rows[('gaussianlss', 'lss')]
    assert glss_lss['per_seed'] == pytest.approx({0: -0.10, 1: 0.05})  # no lss on seed 2
    assert glss_lss['stats'] == pytest.approx((-0.025, -0.10, 0.05))
    assert rows[('gaussianlss_2x', 'lss_2x')]['per_seed'] == {}
    assert rows[('gaussianlss_2x', 'lss_2x')]['stats'] is None
    assert rows[('lss_2x', 'lss')]['per_seed'] == {}  # lss_2x on seed 2 only, lss on 0 and 1
    md = qa.markdown(runs, [])
    assert "| gaussianlss - lss | each method's recipe, 16 epochs | -0.1000 | +0.0500 | - | " \
           '-0.0250 [-0.1000, +0.0500] |' in md
    assert '| gaussianlss_2x - lss_2x |' in md and '| - | - | - | - |' in md
    assert "| gaussianlss_2x - lss_2x | each method's recipe, 32 epochs (equal budget, " \
           'doubled) | - | - | - | - |' in md


def test_a_run_without_its_run_info_is_refused(tmp_path):
    work = tmp_path / 'gaussianlss' / 'seed0'
    work.mkdir(parents=True)
    assert qa.collect_run(work) is None  # not finished
    (work / 'results.json').write_text('{}')
    with pytest.raises(FileNotFoundError, match='ablation_run.json'):
        qa.collect_run(work)


@pytest.mark.slow  # two one-epoch quickstarts on tiny worlds: ~2-3 min on 2 busy cores
def test_a_two_run_grid_trains_collects_and_keeps_its_records(tmp_path, monkeypatch):
    # relative paths are the caller's, as for every tool (not the repository's)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / 'table'
    common = ['--preset', 'tiny', '--epochs', '1', '--seeds', '1', '--data-prefix', 'nus',
              '--work-root', 'runs', '--out-dir', 'table']
    runs = qa.main(['--settings', 'gaussianlss', 'single_scale', '--jobs', '2', *common])
    assert [(r['setting'], r['seed']) for r in runs] == [('gaussianlss', 1), ('single_scale', 1)]
    for r in runs:
        assert 0.0 <= r['iou'] <= 1.0 and r['epochs'] == 1
        assert 0.0 <= r['retained_fraction'] <= 1.0 and r['abs_rel'] > 0
    assert (tmp_path / 'nus_seed1' / 'nuscenes_infos_val.pkl').is_file()  # world 1
    assert runs[1]['command'].startswith('tools/quickstart.py --data-root nus_seed1 --work-dir '
                                         'runs/single_scale/seed1 --seed 1')
    assert "model.view_transform.bev_scales=(96,)" in runs[1]['command']
    dumped = (tmp_path / 'runs' / 'single_scale' / 'seed1' / 'config.py').read_text()
    assert 'bev_scales=(96, )' in dumped or 'bev_scales=(\n' in dumped
    saved = json.loads((out / qa.RESULTS_JSON).read_text())['runs']
    assert saved == json.loads(json.dumps(runs))
    md = (out / qa.RESULTS_MD).read_text()
    assert '| single_scale | 1 |' in md and 'lss/seed0' in md  # the rest of the grid: not run

    # a finished run is not trained again
    log = tmp_path / 'runs' / 'gaussianlss' / 'seed1' / 'quickstart.log'
    before = log.stat().st_mtime_ns
    qa.main(['--settings', 'gaussianlss', *common])
    assert log.stat().st_mtime_ns == before

    # the table keeps the recorded runs when their work dirs are gone
    for p in sorted((tmp_path / 'runs').rglob('*'), key=lambda p: -len(p.parts)):
        p.unlink() if p.is_file() or p.is_symlink() else p.rmdir()
    kept = qa.main(['--collect-only', *common])
    assert [(r['setting'], r['seed'], r['iou']) for r in kept] == [
        (r['setting'], r['seed'], r['iou']) for r in runs]
    assert sorted(os.listdir(out)) == [qa.RESULTS_JSON, qa.RESULTS_MD]
