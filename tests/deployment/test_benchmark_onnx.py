"""tools/analysis_tools/benchmark_onnx.py on the quickstart model (random init, 1 warm-up,
1 iteration, 1 thread): every backend's row, finite numbers, the ratios to eager and the
outputs against eager's; a torch.compile that fails is a row, not a crash; and (slow) each
backend in its own process on the tiny set's first batch, with the standard-operators file."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from onnx_test_utils import need_custom_ops, need_onnx

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / 'configs' / 'quickstart' / 'gaussianlss_quickstart_cpu.py'
TINY = REPO / 'configs' / 'quickstart' / 'gaussianlss_tiny_cpu.py'
LABELS = {'eager': 'PyTorch eager', 'compile': 'torch.compile', 'ort': 'ONNX Runtime, custom node',
          'ort-standard': 'ONNX Runtime, standard operators only'}
FAST = ['--warmup', '1', '--iters', '1', '--threads', '1']


def _tool():
    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    return tool_utils.load_tool(REPO / 'tools' / 'analysis_tools' / 'benchmark_onnx.py')


def _check_measured(row: dict, eager: dict) -> None:
    assert row['status'] == 'ok', row
    for key in ('ms_per_sample', 'ms_per_sample_min', 'first_call_s', 'setup_s',
                'peak_rss_mib', 'rss_start_mib', 'latency_vs_eager', 'peak_rss_vs_eager'):
        assert math.isfinite(row[key]) and row[key] > 0, (key, row)
    assert row['peak_rss_mib'] >= row['rss_start_mib'] > 50
    assert row['latency_vs_eager'] == pytest.approx(row['ms_per_sample'] / eager['ms_per_sample'])
    assert 0 <= row['max_abs_diff_vs_eager'] < 1e-3  # the same network on the same inputs


def _table_rows(printed: str) -> dict[str, list[str]]:
    rows = {}
    for line in printed.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if line.startswith('| ') and cells[0] != 'backend':
            rows[cells[0]] = cells[1:]
    return rows


def test_every_backend_row_on_the_quickstart_model(tmp_path, capsys):
    need_custom_ops()
    out_json, out_md = tmp_path / 'bench.json', tmp_path / 'bench.md'
    # dynamo alone (backend 'eager'): inductor's compilation takes minutes on a CPU
    res = _tool().main(['--model', str(QUICKSTART), *FAST, '--compile-backend', 'eager',
                        '--in-process', '--out-json', str(out_json), '--out-md', str(out_md)])
    printed = capsys.readouterr().out
    assert json.loads(out_json.read_text()) == json.loads(json.dumps(res))
    assert printed.strip().endswith(out_md.read_text().strip())
    (run,) = res['models']
    assert (run['name'], run['kind'], run['blend']) == ('gaussianlss_quickstart_cpu',
                                                        'segmentor', 'alpha')
    assert (run['batch_size'], run['num_views'], run['image_size']) == (1, 6, [96, 256])
    assert list(run['backends']) == ['eager', 'compile', 'ort', 'ort-standard']
    eager = run['backends']['eager']
    assert eager['latency_vs_eager'] == 1.0 and eager['max_abs_diff_vs_eager'] == 0.0
    for backend in ('eager', 'compile', 'ort'):
        _check_measured(run['backends'][backend], eager)
    standard = run['backends']['ort-standard']
    assert standard['status'] == 'n/a' and "blend='alpha'" in standard['reason']
    assert run['exports']['custom']['mib'] > 0.1 and 'standard' not in run['exports']

    rows = _table_rows(printed)
    assert len(rows) == 4
    for backend, label in LABELS.items():
        (cells,) = [c for name, c in rows.items() if name.startswith(label)]
        if backend == 'ort-standard':
            assert cells[0].startswith('n/a: ')
        else:  # every column a finite number
            assert all(math.isfinite(float(c)) for c in cells), (backend, cells)


def test_a_compile_that_fails_is_reported_in_its_row(tmp_path):
    need_onnx()
    res = _tool().main(['--model', str(QUICKSTART), '--backends', 'eager', 'compile',
                        '--compile-backend', 'no_such_backend', '--warmup', '0', '--iters', '1',
                        '--threads', '1', '--in-process'])
    backends = res['models'][0]['backends']
    assert backends['eager']['status'] == 'ok'
    assert backends['compile']['status'] == 'failed'
    assert 'no_such_backend' in backends['compile']['reason']
    tool = _tool()
    assert f"| torch.compile (no_such_backend) | failed: {backends['compile']['reason']}" in \
        tool.tables(res)
    with pytest.raises(SystemExit):
        tool.parse_args(['--model', 'a.py', 'b.pth', 'c'])
    with pytest.raises(FileNotFoundError, match='config file not found'):
        tool.main(['--model', str(tmp_path / 'missing.py')])


@pytest.mark.slow
def test_each_backend_in_its_own_process(tiny_nuscenes_root, tmp_path):
    """The default mode: one child process per backend (its own peak memory), the inputs the
    first test batch; blend='sum', so the standard-operators file is measured too."""
    need_custom_ops()
    res = _tool().main(['--model', str(TINY), '--data-root', str(tiny_nuscenes_root),
                        '--blend', 'sum', '--backends', 'eager', 'ort', 'ort-standard',
                        '--warmup', '0', '--iters', '1', '--threads', '1',
                        '--work-dir', str(tmp_path)])
    (run,) = res['models']
    assert run['inputs'] == 'dataset' and run['blend'] == 'sum'
    eager = run['backends']['eager']
    for backend in ('eager', 'ort', 'ort-standard'):
        _check_measured(run['backends'][backend], eager)
    assert set(run['exports']) == {'custom', 'standard'}
    # an ONNX Runtime process loads neither mmdet3d nor the model: less than eager's peak
    assert run['backends']['ort']['peak_rss_mib'] < eager['peak_rss_mib']
    assert (tmp_path / '00_gaussianlss_tiny_cpu' / 'gaussianlss_tiny_cpu_standard.onnx').is_file()
