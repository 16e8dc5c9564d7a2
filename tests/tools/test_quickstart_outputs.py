"""tools/quickstart.py end to end on the tiny synthetic set (one epoch): what it writes into
the work dir, and that it keeps one copy of the checkpoint."""
from __future__ import annotations

import json

import pytest


@pytest.mark.slow  # ~1-2 min on 2 busy cores
def test_quickstart_reports_the_epoch_checkpoint_without_copying_it(tiny_nuscenes_root,
                                                                    tmp_path):
    from tools import quickstart

    work = tmp_path / 'qs'
    results = quickstart.main(['--data-root', str(tiny_nuscenes_root), '--work-dir', str(work),
                               '--epochs', '1', '--threads', '1', '--cfg-options',
                               'train_dataloader.num_workers=0',
                               'train_dataloader.persistent_workers=False',
                               'val_dataloader.num_workers=0',
                               'val_dataloader.persistent_workers=False',
                               'test_dataloader.num_workers=0',
                               'test_dataloader.persistent_workers=False'])
    assert results['checkpoint'] == str(work / 'epoch_1.pth')
    assert json.loads((work / 'results.json').read_text())['checkpoint'] == str(
        work / 'epoch_1.pth')
    assert (work / 'epoch_1.pth').is_file()
    assert (work / 'last_checkpoint').read_text().strip() == str(work / 'epoch_1.pth')
    assert sorted(p.name for p in work.glob('*.pth')) == ['epoch_1.pth']  # no duplicate
    for name in ('config.py', 'quickstart.png'):
        assert (work / name).is_file()
    assert 'vehicle/iou_max' in results['metrics']
