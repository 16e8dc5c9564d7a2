"""tools/analysis_tools/plot_log.py on hand-written mmengine scalars.json files (no seaborn)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

# an epoch-based run: 2 epochs of 4 iterations logged every 2, validation after each epoch
# (step = the epoch), and iteration 4 logged twice (a resume: the second value wins)
RECORDS = [
    {'lr': 0.01, 'loss': 1.0, 'time': 0.3, 'epoch': 1, 'iter': 2, 'step': 2},
    {'lr': 0.01, 'loss': 0.9, 'time': 0.3, 'epoch': 1, 'iter': 4, 'step': 4},
    {'vehicle/iou@0.50': 0.10, 'data_time': 0.01, 'time': 0.1, 'step': 1},
    {'lr': 0.01, 'loss': 0.8, 'time': 0.3, 'epoch': 1, 'iter': 4, 'step': 4},
    {'lr': 0.005, 'loss': 0.7, 'time': 0.3, 'epoch': 2, 'iter': 6, 'step': 6},
    {'lr': 0.005, 'loss': 0.5, 'time': 0.3, 'epoch': 2, 'iter': 8, 'step': 8},
    {'vehicle/iou@0.50': 0.25, 'data_time': 0.01, 'time': 0.1, 'step': 2},
]


def _work_dir(root: Path, name: str, records: list[dict], stamp='20260101_000000') -> Path:
    vis = root / name / stamp / 'vis_data'
    vis.mkdir(parents=True)
    (vis / 'scalars.json').write_text(''.join(json.dumps(r) + '\n' for r in records))
    return root / name


def test_series_put_training_at_iter_and_validation_at_its_epochs_end():
    from tools.analysis_tools import plot_log
    assert plot_log.series(RECORDS, 'loss') == ([2, 4, 6, 8], [1.0, 0.8, 0.7, 0.5])
    assert plot_log.series(RECORDS, 'vehicle/iou@0.50') == ([4, 8], [0.10, 0.25])
    # an iteration-based run: no 'epoch', validation's step is the iteration
    by_iter = [{'loss': 1.0, 'iter': 5, 'step': 5}, {'mIoU': 0.3, 'step': 5},
               {'loss': 0.5, 'iter': 10, 'step': 10}, {'mIoU': 0.4, 'step': 10}]
    assert plot_log.series(by_iter, 'mIoU') == ([5, 10], [0.3, 0.4])
    with pytest.raises(KeyError, match="no record has 'acc'; the log has: lr, loss, time"):
        plot_log.series(RECORDS, 'acc')


def test_cli_plots_two_runs_and_prints_the_table(tmp_path):
    a = _work_dir(tmp_path, 'glss', RECORDS, stamp='20260101_000000')
    # an older run in the same work dir is ignored: the newest timestamp wins
    old = a / '20251231_000000' / 'vis_data'
    old.mkdir(parents=True)
    (old / 'scalars.json').write_text(json.dumps({'loss': 99.0, 'iter': 1, 'step': 1}) + '\n')
    b = _work_dir(tmp_path, 'lss', [{**r, 'loss': 2 * r['loss']} if 'loss' in r else r
                                    for r in RECORDS])
    out = tmp_path / 'plots' / 'log.png'
    done = subprocess.run([sys.executable, str(REPO / 'tools/analysis_tools/plot_log.py'), str(a),
                           str(b), '--keys', 'loss', 'vehicle/iou@0.50', '--out', str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    rows = [line for line in done.stdout.splitlines() if line.startswith(('| glss', '| lss'))]
    assert rows == ['| glss | loss | 4 | 1 | 0.5 | 0.5 | 1 |',
                    '| lss | loss | 4 | 2 | 1 | 1 | 2 |',
                    '| glss | vehicle/iou@0.50 | 2 | 0.1 | 0.25 | 0.1 | 0.25 |',
                    '| lss | vehicle/iou@0.50 | 2 | 0.1 | 0.25 | 0.1 | 0.25 |'], done.stdout
    assert f'wrote {out}' in done.stdout


def test_cli_errors_name_the_available_keys_and_the_missing_log(tmp_path):
    a = _work_dir(tmp_path, 'glss', RECORDS)
    tool = str(REPO / 'tools/analysis_tools/plot_log.py')
    done = subprocess.run([sys.executable, tool, str(a), '--keys', 'acc'],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "no input has the key 'acc'; available: data_time, loss, lr, time, " \
        'vehicle/iou@0.50' in done.stderr
    empty = tmp_path / 'empty'
    empty.mkdir()
    done = subprocess.run([sys.executable, tool, str(empty)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2
    assert f'no vis_data/scalars.json under {empty}' in done.stderr
    assert 'Traceback' not in done.stderr
