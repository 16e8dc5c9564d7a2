"""The analysis tools on the tiny synthetic set: the retained-Gaussians hook and its plot,
the k sweep (train + test two k values, then collect them again), IoU vs distance."""
from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest


def _tool(name: str):
    return importlib.import_module(f'tools.analysis_tools.{name}')


def _png(path: Path, min_w: int = 300, min_h: int = 200) -> np.ndarray:
    import cv2

    assert path.is_file(), f'{path} was not written'
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] >= min_w and img.shape[0] >= min_h, img.shape
    assert img.std() > 5, f'{path} looks blank'
    return img


@pytest.fixture(scope='module')
def sweep(tiny_cfg, tmp_path_factory):
    """Two k values of the tiny config, trained 2 epochs (1 sample) and tested."""
    root = tmp_path_factory.mktemp('k_sweep')
    summary = _tool('k_sweep').main([str(tiny_cfg), '--ks', '0.5', '2.0', '--work-root',
                                     str(root)])
    return root, summary


def test_k_sweep_trains_tests_and_collects(sweep, capsys):
    root, summary = sweep
    runs = summary['runs']
    assert [r['k'] for r in runs] == [0.5, 2.0]
    assert summary['metrics'] == ['vehicle/iou_max']
    for r in runs:
        assert 0.0 <= r['metrics']['vehicle/iou_max'] <= 1.0
        assert Path(r['checkpoint']).is_file()
        # the run really used its k
        cfg_dump = sorted(Path(r['work_dir']).glob('*.py'))
        assert cfg_dump and f"error_tolerance={r['k']}" in cfg_dump[0].read_text().replace(
            ' ', '')
    table = (root / 'k_sweep.md').read_text()
    assert table.splitlines()[0].startswith('| k | config | vehicle/iou_max')
    assert len(table.strip().splitlines()) == 4
    _png(root / 'k_sweep.png')
    # collecting the finished runs again (no training) gives the same table
    again = _tool('k_sweep').main(['--work-dirs', str(root / 'glss_tiny_k0.5'),
                                   str(root / 'glss_tiny_k2'), '--out-dir',
                                   str(root / 'collected')])
    assert [r['metrics'] for r in again['runs']] == [r['metrics'] for r in runs]
    # a work dir of a plain training (no k_sweep_result.json): metrics from the val log
    (root / 'glss_tiny_k2' / 'k_sweep_result.json').unlink()
    plain = _tool('k_sweep').collect(root / 'glss_tiny_k2')
    assert plain['k'] == 2.0
    assert plain['metrics']['vehicle/iou_max'] == pytest.approx(
        runs[1]['metrics']['vehicle/iou_max'], abs=1e-6)


def test_retained_gaussians_hook_and_plot(sweep, capsys):
    root, summary = sweep
    work = Path(summary['runs'][0]['work_dir'])
    lines = (work / 'retained_gaussians.jsonl').read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert [r['epoch'] for r in recs] == [1, 2]
    for r in recs:
        assert 0.0 < r['retained_fraction'] <= 1.0
        assert r['retained_per_sample'] == pytest.approx(
            r['retained_fraction'] * r['gaussians_per_sample'], rel=1e-6)
        # 6 views x (96 / 8) x (256 / 8) feature pixels
        assert r['gaussians_per_sample'] == 6 * 12 * 32
        assert r['iterations'] == 1 and r['opacity_threshold'] == pytest.approx(0.01)
    out = _tool('plot_retained_gaussians').main([str(work), '--out', str(root / 'ret.png')])
    _png(out)
    printed = capsys.readouterr().out
    assert '| run | epoch | retained %' in printed
    with pytest.raises(FileNotFoundError, match='retained_gaussians.jsonl'):
        _tool('plot_retained_gaussians').read_records(root)


def test_iou_vs_distance(sweep, tiny_cfg, tmp_path, capsys):
    _, summary = sweep
    ckpt = summary['runs'][0]['checkpoint']
    out = tmp_path / 'dist'
    res = _tool('iou_vs_distance').main([str(tiny_cfg), ckpt, '--distances', '0', '8', '16',
                                         '--out-dir', str(out)])
    curve = res['glss_tiny']['vehicle']
    assert curve['distances_m'] == [0.0, 8.0, 16.0]
    assert all(0.0 <= v <= 1.0 for v in curve['iou'])
    metrics = json.loads((out / 'glss_tiny_metrics.json').read_text())
    # beyond 0 m is every pixel: the plain IoU
    assert curve['iou'][0] == pytest.approx(metrics['vehicle/iou_max'])
    _png(out / 'iou_vs_distance.png')
    assert '| min distance (m) | vehicle iou_max |' in (out / 'iou_vs_distance.md').read_text()
    # plotting again from the stored metrics needs no model
    again = _tool('iou_vs_distance').main(['--from-json', str(out / 'glss_tiny_metrics.json'),
                                           '--out-dir', str(tmp_path / 'again')])
    assert again['glss_tiny_metrics']['vehicle'] == curve
    with pytest.raises(KeyError, match='beyond'):
        _tool('iou_vs_distance').distance_curves({'vehicle/iou_max': 0.3})
