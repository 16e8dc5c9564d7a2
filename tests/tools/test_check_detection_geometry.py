"""tools/analysis_tools/check_detection_geometry.py: the detection pipeline's boxes agree with the
rendered objects after every augmentation, and the check sees a box whose heading, centre or
image matrix is wrong."""
from __future__ import annotations

import importlib
import math
from pathlib import Path

import numpy as np
import pytest

from tools.analysis_tools import check_detection_geometry as geo

TRANSFORMS = 'projects.GaussianLSS.gaussianlss.datasets.transforms'


@pytest.fixture(scope='module')
def debug_root(tmp_path_factory) -> Path:
    from projects.GaussianLSS.nuscenes_synthetic import generate_synthetic_nuscenes
    from tools.dataset_converters import create_data

    root = Path(generate_synthetic_nuscenes(tmp_path_factory.mktemp('dbg') / 'nus', preset='tiny',
                                            seed=0, write_debug=True))
    create_data.main(['nuscenes', '--root-path', str(root), '--version', 'v1.0-mini',
                      '--max-sweeps', '0'])
    return root


@pytest.fixture(scope='module')
def quickstart(debug_root):
    _, ds_cfg, dataset = geo.build_dataset(None, str(debug_root))
    loaders, rest = geo._split_pipeline(ds_cfg.pipeline)
    tail = [p for p in rest if p['type'] not in ('GaussianLSSImageAug', 'GaussianLSSBEVAug')]
    return dataset, loaders, tail


def _run(quickstart, root, case: str, index: int = 0) -> dict:
    dataset, loaders, tail = quickstart
    img_aug, bev_aug = geo.fixed_cases()[case]
    return geo.run_case(dataset, index, loaders, [img_aug, bev_aug] + tail, root, 0)


def test_every_fixed_augmentation_keeps_the_boxes_on_the_rendered_objects(quickstart,
                                                                          debug_root):
    for case in geo.fixed_cases():
        r = _run(quickstart, debug_root, case)
        assert r['objects'] >= 3, case
        assert r['inside'] >= 0.95, (case, r['inside'])
        assert r['yaw_err'] < 0.02, (case, r['yaw_err'])
        assert r['centre_err'] < 1e-3, (case, r['centre_err'])
        assert r['inverse_err'] < 1e-3, (case, r['inverse_err'])
        assert r['colour_r'] > 0.8 and r['colour_r_shuffled'] < 0.3, case
        if not math.isnan(r['front_ok']):
            assert r['front_ok'] == 1.0, case


def test_a_heading_turned_by_pi_is_seen(quickstart, debug_root, monkeypatch):
    """A BEV stage that leaves every heading backwards: the footprints (and so the lifting
    check) are unchanged, the orientation check reads pi."""
    bev_aug = importlib.import_module(TRANSFORMS + '.bev_aug')

    real = bev_aug.transform_boxes_bev

    def backwards(boxes, m):
        out = real(boxes, m)
        out[:, 6] = (out[:, 6] + 2 * np.pi) % (2 * np.pi) - np.pi
        return out

    monkeypatch.setattr(bev_aug, 'transform_boxes_bev', backwards)
    r = _run(quickstart, debug_root, 'bev flip x')
    assert r['inside'] >= 0.95
    assert abs(r['yaw_err'] - math.pi) < 0.05


def test_a_yaw_that_ignores_the_flip_and_a_wrong_matrix_are_seen(quickstart, debug_root,
                                                                 monkeypatch):
    bev_aug = importlib.import_module(TRANSFORMS + '.bev_aug')
    image_aug = importlib.import_module(TRANSFORMS + '.image_aug')

    real = bev_aug.transform_boxes_bev

    def keep_yaw(boxes, m):  # centres mirrored, headings not
        out = real(boxes, m)
        out[:, 6] = np.asarray(boxes)[:, 6]
        return out

    monkeypatch.setattr(bev_aug, 'transform_boxes_bev', keep_yaw)
    r = _run(quickstart, debug_root, 'bev flip y')
    assert r['yaw_err'] > 0.5 or r['inside'] < 0.9
    monkeypatch.setattr(bev_aug, 'transform_boxes_bev', real)

    real_affine = image_aug.affine3_to_aug4

    def shifted(a):  # the recorded matrix 6 pixels off the warp
        m = real_affine(a)
        m[0, 3] += 6.0
        return m

    monkeypatch.setattr(image_aug, 'affine3_to_aug4', shifted)
    r = _run(quickstart, debug_root, 'image resize 0.55 crop')
    assert r['inside'] < 0.9 or r['colour_r'] < 0.8


def test_the_configs_pipelines_and_the_table(quickstart, debug_root):
    results = geo.check([str(geo.Path(__file__).resolve().parents[2] / 'configs' / 'quickstart'
                             / 'bevdet_quickstart_cpu.py')], str(debug_root), samples=1,
                        draws=1)
    rows = [r for r in results if 'draw' in r['case']]
    assert rows and all(r['inside'] >= 0.95 and r['yaw_err'] < 0.02 for r in rows)
    text = geo.table(results)
    assert text.splitlines()[0].startswith('| case | objects | inside | yaw_err')
    assert len(text.splitlines()) == 2 + len(geo.fixed_cases()) + 1
