"""tools/analysis_tools/heading_errors.py: the tiny set's own ground truth as a submission has
every matched heading aligned; turned by pi every heading is reversed; turned by pi/2 neither,
and the histogram moves as a whole."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pyquaternion import Quaternion

from projects.GaussianLSS.gaussianlss_tools import tool_utils

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope='module')
def tool():
    return tool_utils.load_tool(REPO / 'tools' / 'analysis_tools' / 'heading_errors.py')


def _submission(root: Path, path: Path, turn: float) -> Path:
    """The mini_val ground truth as predictions (score 1), each box turned by ``turn`` rad."""
    from nuscenes import NuScenes
    from nuscenes.eval.common.loaders import load_gt
    from nuscenes.eval.detection.data_classes import DetectionBox

    gt = load_gt(NuScenes('v1.0-mini', dataroot=str(root), verbose=False), 'mini_val',
                 DetectionBox)
    results = {}
    for tok in gt.sample_tokens:
        results[tok] = []
        for box in gt[tok]:
            d = {k: v.tolist() if hasattr(v, 'tolist') else v
                 for k, v in box.serialize().items()}
            rot = Quaternion(axis=[0, 0, 1], angle=turn) * Quaternion(d['rotation'])
            d.update(rotation=list(rot), detection_score=1.0,
                     attribute_name=d['attribute_name'] or '')
            results[tok].append(d)
    meta = dict(use_camera=True, use_lidar=False, use_radar=False, use_map=False,
                use_external=False)
    path.write_text(json.dumps(dict(meta=meta, results=results)))
    return path


@pytest.mark.parametrize('turn, aligned, reversed_', [(0.0, 1.0, 0.0), (math.pi, 0.0, 1.0),
                                                      (math.pi / 2, 0.0, 0.0)])
def test_turned_ground_truth(tool, tiny_nuscenes_root, tmp_path, turn, aligned, reversed_):
    sub = _submission(tiny_nuscenes_root, tmp_path / 'results_nusc.json', turn)
    report = tool.main([str(sub), '--data-root', str(tiny_nuscenes_root), '--classes', 'car',
                        'pedestrian', '--out', str(tmp_path / 'h.json')])
    car = report['car']
    assert car['matched'] >= 5  # the tiny set's val frame holds cars within 50 m
    assert car['aligned'] == aligned and car['reversed'] == reversed_
    centres = [(a + b) / 2 for a, b in zip(car['edges'][:-1], car['edges'][1:])]
    # every error in the bin of the turn (pi wraps to -pi: the first bin)
    expected = -math.pi if turn == math.pi else turn
    full = [c for c, n in zip(centres, car['histogram']) if n]
    assert len(full) == 1 and abs(full[0] - expected) < math.pi / 8 + 1e-9, car['histogram']
    assert json.loads((tmp_path / 'h.json').read_text())['classes']['car'] == car


def test_results_of_another_split_are_refused(tool, tiny_nuscenes_root, tmp_path):
    sub = tmp_path / 'results_nusc.json'
    sub.write_text(json.dumps(dict(meta=dict(use_camera=True), results={'not-a-token': []})))
    with pytest.raises(ValueError, match='no predictions for'):
        tool.main([str(sub), '--data-root', str(tiny_nuscenes_root)])
