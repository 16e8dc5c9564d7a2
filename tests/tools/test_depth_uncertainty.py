"""Depth uncertainty against LiDAR on the tiny synthetic set: the projection lands where the
model's rays are, hand-built predictions with known answers (AbsRel 0, 68 % coverage at
1 sigma, AUSE of an oracle and of a shuffled uncertainty), and the CLI end to end.

The hand-built predictions replace the aux the view transformer returns (a forward hook
that returns its result with a hand-built aux), at the pixels the first, ordinary pass found
LiDAR points in; the tool then runs as it always does, so the pixel bookkeeping between the
LiDAR side and the prediction side is part of what is tested.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from tool_test_helpers import write_tiny_config

from projects.GaussianLSS.gaussianlss_tools import depth_uncertainty as du
from projects.GaussianLSS.gaussianlss.geometry import depth_moments_np
from projects.GaussianLSS.gaussianlss.structures import (CameraInputs, ViewTransformAux,
                                                         ViewTransformResult)
from tools.analysis_tools import depth_uncertainty as du_cli
from projects.GaussianLSS.gaussianlss_tools import tool_utils


@pytest.fixture(scope='module')
def glss(tiny_nuscenes_root, tmp_path_factory):
    """Random-init quickstart GaussianLSS over the 3 tiny val samples, and its pairs."""
    cfg_path = write_tiny_config(tmp_path_factory.mktemp('du') / 'glss_du.py',
                                 tiny_nuscenes_root, val=3)
    cfg = tool_utils.load_config(cfg_path)
    torch.manual_seed(0)
    model = tool_utils.build_model(cfg)
    loader = tool_utils.build_loader(cfg, 'test')
    pairs = du.collect_lidar_pairs(model, loader)
    return dict(cfg=cfg, cfg_path=cfg_path, model=model, loader=loader, pairs=pairs)


def run_with_aux(glss, make_aux) -> du.PixelPairs:
    """Collect again with the view transformer's returned aux replaced by
    ``make_aux(sample_index, target_map)``; ``target_map`` (N, fH, fW) holds the first pass's
    LiDAR depth per pixel (NaN: none)."""
    first = glss['pairs']
    vt = glss['model'].view_transform
    counter = iter(range(10 ** 6))

    def hook(module, inputs, output):
        s = next(counter)  # batch size 1: batch index = sample index
        n = output.aux.depth.shape[1]
        tmap = np.full((n, *first.feature_size), np.nan)
        sel = first.sample == s
        tmap[first.view[sel], first.row[sel], first.col[sel]] = first.target[sel]
        return ViewTransformResult(output.bev, make_aux(s, tmap))  # replaces the output

    handle = vt.register_forward_hook(hook)
    try:
        return du.collect_lidar_pairs(glss['model'], glss['loader'])
    finally:
        handle.remove()


def aux_from(probs: np.ndarray, mean: np.ndarray, var: np.ndarray) -> ViewTransformAux:
    """A batch-of-1 aux from (N, fH, fW, D) probabilities and (N, fH, fW) moments."""
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)[None]  # noqa: E731
    return ViewTransformAux(depth=t(np.moveaxis(probs, -1, 1)), depth_mean=t(mean),
                            depth_var=t(var), opacity=torch.ones(t(mean).shape,
                                                                 dtype=torch.float64))


def test_lidar_point_lands_at_its_feature_pixel(glss):
    """Points built on the model's own ray of feature pixel (view 1, row 7, column 20) and
    inside that pixel, with the real cameras of a tiny-set sample, land there."""
    model, pairs = glss['model'], glss['pairs']
    data = next(iter(glss['loader']))
    samples = model.data_preprocessor(data, False)['data_samples']
    cams = CameraInputs.from_metainfo(samples, 6, 'cpu')
    view, row, col = 1, 7, 20
    rays = model.view_transform.rays(pairs.feature_size, cams)
    o = rays.origins[0, view].double()
    r = rays.directions[0, view, row, col].double()
    centre = [o + d * r for d in (13.7, -5.0)]  # -5: behind the camera, dropped
    from projects.GaussianLSS.gaussianlss.geometry import unproject_pixels
    s_y, s_x = pairs.stride
    pix = torch.tensor([[[(col + 0.2) * s_x, (row + 0.9) * s_y],
                         [(col + 0.8) * s_x, (row + 0.1) * s_y]]], dtype=torch.float64)
    off = unproject_pixels(pix[None], torch.tensor([[[14.1, 20.0]]], dtype=torch.float64),
                           cams.lidar2img[:1, view:view + 1], cams.img_aug[:1, view:view + 1],
                           cams.lidar_aug[:1])[0, 0]
    pts = torch.cat([torch.stack(centre), off]).numpy()
    lid = du.lidar_feature_depths(pts, cams.lidar2img[0].numpy(), cams.img_aug[0].numpy(),
                                  pairs.feature_size, pairs.stride,
                                  samples[0].metainfo['img_shape'])
    hit = (lid.view == view) & (lid.row == row) & (lid.col == col)
    assert hit.sum() == 1 and ((lid.view == view) & ~hit).sum() == 0
    assert lid.count[hit][0] == 3  # the point behind the camera is not counted
    assert lid.depth[hit][0] == pytest.approx(14.1, abs=1e-6)  # median of 13.7, 14.1, 20.0
    assert lid.spread[hit][0] == pytest.approx(np.std([13.7, 14.1, 20.0]), abs=1e-6)


def test_first_pass_finds_lidar_in_every_camera(glss):
    p = glss['pairs']
    assert p.num_samples == 3 and p.view_transform == 'GaussianLSSTransform'
    assert set(p.view.tolist()) == set(range(6)) and set(p.sample.tolist()) == {0, 1, 2}
    assert len(p.target) > 500 and (p.target > 0).all()


def test_distribution_centred_on_lidar_scores_abs_rel_zero(glss):
    """Two neighbouring bins weighted by linear interpolation have mean exactly ``t`` for a
    target between the first and last bin centre (the hull); in the outer half bins the mean
    is the nearest centre, so the exact score is read on the hull's distance bin."""
    c = glss['pairs'].bin_centers
    w = c[1] - c[0]

    def make(s, tmap):
        t = np.clip(np.nan_to_num(tmap, nan=10.0), c[0], c[-1])
        k = np.clip(np.floor((t - c[0]) / w).astype(int), 0, len(c) - 2)
        a = (t - c[k]) / w
        probs = np.zeros(t.shape + (len(c),))
        np.put_along_axis(probs, k[..., None], (1 - a)[..., None], -1)
        np.put_along_axis(probs, k[..., None] + 1, a[..., None], -1)
        mean, var = depth_moments_np(probs.reshape(-1, len(c)), c)
        return aux_from(probs, mean.reshape(t.shape), var.reshape(t.shape))

    pairs = run_with_aux(glss, make)
    res = du.evaluate_pairs(pairs, distance_bins=(c[0], c[-1]))
    hull = res['metrics'][f'{c[0]:g}-{c[-1]:g} m']
    assert hull['n_pixels'] > 500
    assert hull['abs_rel'] < 1e-9 and hull['rmse'] < 1e-8
    # the outer half bins are off by at most half a bin
    assert res['metrics']['all']['rmse'] <= w / 2


def test_calibrated_gaussian_covers_68_percent(glss):
    """Means drawn from N(t, sigma^2) with a depth-dependent sigma: the coverage of
    mean +- k sigma is a binomial fraction with p = erf(k / sqrt 2); within 5 standard
    deviations of it (and the Gaussian NLL within 5 of its expectation)."""
    rng = np.random.default_rng(0)
    draws = {}

    def make(s, tmap):
        t = np.nan_to_num(tmap, nan=10.0)
        sigma = 0.3 + 0.05 * t
        mean = t + sigma * rng.standard_normal(t.shape)
        probs = np.full(t.shape + (len(glss['pairs'].bin_centers),), 1.0)
        draws[s] = sigma
        return aux_from(probs / probs.shape[-1], mean, sigma ** 2)

    pairs = run_with_aux(glss, make)
    res = du.evaluate_pairs(pairs)
    m = res['metrics']['all']
    n = m['n_pixels']
    assert n > 500
    for k, p in du.GAUSSIAN_COVERAGE.items():
        sd = math.sqrt(p * (1 - p) / n)
        assert abs(m['coverage'][k] - p) < 5 * sd + 1e-12, (k, m['coverage'][k], p, n)
    sel = pairs.in_range()
    # E[NLL] = 0.5 log(2 pi sigma^2) + E[z^2] / 2, and z^2 / 2 has variance 1 / 2
    expected = np.mean(0.5 * np.log(2 * np.pi * pairs.var[sel])) + 0.5
    assert abs(m['nll_gaussian'] - expected) < 5 * math.sqrt(0.5 / n)

    # the same errors, ranked: by the true error (oracle) and shuffled
    err = np.abs(pairs.mean - pairs.target) / pairs.target
    oracle = dataclasses.replace(pairs, var=err ** 2)
    shuffled = dataclasses.replace(pairs, var=rng.permutation(err ** 2))
    a_oracle = du.evaluate_pairs(oracle)['metrics']['all']
    a_shuffled = du.evaluate_pairs(shuffled)['metrics']['all']
    assert a_oracle['ause'] == pytest.approx(0.0, abs=1e-12)
    assert a_shuffled['ause'] > 0.5 * a_shuffled['ause_random'] > 0


def test_cli_glss_opacity_weighted(tiny_cfg, random_checkpoint, tmp_path, capsys):
    out = tmp_path / 'out'
    res = du_cli.main([str(tiny_cfg), str(random_checkpoint), '--out-dir', str(out),
                       '--opacity-weighted'])
    printed = capsys.readouterr().out
    assert '| depth bin | pixels | AbsRel' in printed and 'cov@1 (%)' in printed
    for name in ('depth_uncertainty.md', 'depth_uncertainty.json', 'depth_calibration.png',
                 'depth_error_vs_sigma.png', 'depth_sparsification.png'):
        assert (out / name).stat().st_size > 0, name
    saved = json.loads((out / 'depth_uncertainty.json').read_text())
    assert saved['opacity_weighted'] and saved['view_transform'] == 'GaussianLSSTransform'
    assert saved['metrics']['all']['n_pixels'] == res['metrics']['all']['n_pixels'] > 0
    # default bins: the quickstart's depth range (1, 35) m in three
    assert set(saved['metrics']) == {'all', '1-12.3 m', '12.3-23.7 m', '23.7-35 m'}
    assert set(saved['metrics']['all']['coverage']) == {'0.5', '1.0', '2.0', '3.0'}
    assert saved['metrics']['all']['weight_sum'] < saved['metrics']['all']['n_pixels']


def test_cli_lss(tiny_lss_cfg, tmp_path):
    res = du_cli.main([str(tiny_lss_cfg), 'none', '--out-dir', str(tmp_path),
                       '--max-samples', '1'])
    assert res['view_transform'] == 'LSSBaselineTransform' and res['num_samples'] == 1
    assert res['variance_source'].startswith('the distribution')
    assert 0 < res['metrics']['all']['sigma_rms'] < 35
    with pytest.raises(ValueError, match='opacity'):
        du_cli.main([str(tiny_lss_cfg), 'none', '--out-dir', str(tmp_path),
                     '--opacity-weighted'])


def test_quickstart_depth_summary_and_picture(glss, tmp_path):
    """tools/quickstart.py's summary (the numbers it prints and stores) and its picture with
    the calibration panel, on a runner-like object (model + test dataloader)."""
    import types

    import cv2

    from tools import quickstart

    runner = types.SimpleNamespace(model=glss['model'], test_dataloader=glss['loader'])
    depth = quickstart.depth_summary(runner)
    full = du.evaluate_pairs(glss['pairs'])['metrics']['all']
    assert depth['abs_rel'] == pytest.approx(full['abs_rel'])
    assert depth['coverage_k1'] == pytest.approx(full['coverage'][1.0])
    assert depth['ause'] == pytest.approx(full['ause'])
    json.dumps(depth)  # goes into results.json
    quickstart.save_picture(runner, tmp_path / 'plain.png')
    quickstart.save_picture(runner, tmp_path / 'q.png', depth['calibration_curve'])
    plain, pic = cv2.imread(str(tmp_path / 'plain.png')), cv2.imread(str(tmp_path / 'q.png'))
    assert pic.shape == plain.shape  # the panel ends row 2, which is narrower than row 1
    rows = np.nonzero((pic != plain).any(axis=(1, 2)))[0]
    # only the calibration panel differs: it sits in row 2, the lower half
    assert len(rows) > 100 and rows.min() > pic.shape[0] // 2
