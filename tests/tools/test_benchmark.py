"""tools/analysis_tools/benchmark.py on the tiny synthetic set: the table, the JSON and the
two-config ratios, with dataset and random inputs."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
STAGES = ['img_backbone', 'img_neck', 'view_transform', 'bev_decoder', 'bev_head']


def _benchmark():
    from tools.analysis_tools import benchmark
    return benchmark


def _check_run(run: dict, view_transform: str) -> None:
    assert run['view_transform'] == view_transform
    assert list(run['stages_ms_per_sample']) == STAGES
    assert all(v > 0 for v in run['stages_ms_per_sample'].values())
    # the stages run inside predict: their sum cannot exceed the hooked predict time
    assert sum(run['stages_ms_per_sample'].values()) <= run['hooked_predict_ms_per_sample'] * 1.01
    assert run['fps'] == pytest.approx(1e3 / run['predict_ms_per_sample'], rel=1e-6)
    assert run['memory_kind'] == 'process_peak_rss'
    assert run['peak_memory_mib'] >= run['rss_before_inference_mib'] > 50
    assert run['num_params_m'] > 0.1


def test_compare_gaussianlss_with_lss(tiny_cfg, tiny_lss_cfg, tmp_path, capsys):
    bm = _benchmark()
    out = tmp_path / 'bench.json'
    res = bm.main([str(tiny_cfg), '--compare', str(tiny_lss_cfg), '--device', 'cpu',
                   '--warmup', '1', '--iters', '2', '--in-process', '--out-json', str(out),
                   '--out-md', str(tmp_path / 'bench.md')])
    printed = capsys.readouterr().out
    assert json.loads(out.read_text()) == json.loads(json.dumps(res))
    a, b = res['runs']
    _check_run(a, 'GaussianLSSTransform')
    _check_run(b, 'LSSBaselineTransform')
    assert 0 < a['retained_fraction'] <= 1
    assert res['ratios']['fps'] == pytest.approx(a['fps'] / b['fps'])
    assert res['ratios']['view_transform_ms'] == pytest.approx(
        a['stages_ms_per_sample']['view_transform'] / b['stages_ms_per_sample']['view_transform'])
    assert 'Comparison (ratio = glss_tiny / lss_tiny)' in printed
    for name in STAGES + ['FPS', 'peak memory MiB']:
        assert name in printed
    # the dataset builder logs to stdout too: the report is the end of it
    assert printed.strip().endswith((tmp_path / 'bench.md').read_text().strip())


def test_random_inputs_and_batch(tiny_cfg, tmp_path):
    bm = _benchmark()
    res = bm.main([str(tiny_cfg), '--inputs', 'random', '--batch-size', '2', '--warmup', '0',
                   '--iters', '1', '--device', 'cpu'])
    run = res['runs'][0]
    _check_run(run, 'GaussianLSSTransform')
    assert run['batch_size'] == 2 and run['num_views'] == 6
    assert run['image_size'] == [96, 256]


@pytest.mark.slow
def test_compare_in_child_processes(tiny_cfg, tiny_lss_cfg, tmp_path):
    """The default --compare mode: each config in its own process (own peak memory)."""
    bm = _benchmark()
    res = bm.main([str(tiny_cfg), '--compare', str(tiny_lss_cfg), '--inputs', 'random',
                   '--warmup', '0', '--iters', '1', '--device', 'cpu', '--threads', '1'])
    assert [r['view_transform'] for r in res['runs']] == ['GaussianLSSTransform',
                                                          'LSSBaselineTransform']
    assert res['ratio_of'] == 'glss_tiny / lss_tiny'


def test_bad_arguments():
    bm = _benchmark()
    with pytest.raises(SystemExit):
        bm.parse_args(['cfg.py', '--iters', '0'])
    with pytest.raises(FileNotFoundError, match='config file not found'):
        bm.main(['/nonexistent/cfg.py', '--iters', '1'])


def test_detector_stages(tmp_path):
    """The stage list also covers the detectors (bev_backbone, bev_neck, bbox_head)."""
    cfg = REPO / 'configs' / 'quickstart' / 'bevdet_quickstart_cpu.py'
    if not cfg.is_file():
        pytest.skip(f'{cfg} is not in this checkout')
    run = _benchmark().main([str(cfg), '--inputs', 'random', '--warmup', '1', '--iters', '1',
                             '--device', 'cpu'])['runs'][0]
    assert list(run['stages_ms_per_sample']) == ['img_backbone', 'img_neck', 'view_transform',
                                                 'bev_backbone', 'bev_neck', 'bbox_head']
    assert all(v > 0 for v in run['stages_ms_per_sample'].values())
