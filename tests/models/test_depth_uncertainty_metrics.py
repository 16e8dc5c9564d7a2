"""The metric functions of gaussianlss_tools/depth_uncertainty.py on hand-computed cases (no model,
no data): the moments it takes from geometry.depth_moments_np, both NLLs, coverage,
sparsification/AUSE, the per-pixel LiDAR median and the distance bins."""
import math

import numpy as np
import pytest

from projects.GaussianLSS.gaussianlss.geometry import depth_moments_np
from projects.GaussianLSS.gaussianlss_tools import depth_uncertainty as du

RANGE = (1.0, 9.0)  # 4 bins of 2 m, centres 2, 4, 6, 8
CENTRES = np.array([2.0, 4.0, 6.0, 8.0])


def test_gaussian_coverage_constants():
    assert [round(100 * du.GAUSSIAN_COVERAGE[k], 1) for k in du.DEFAULT_KS] == \
        [38.3, 68.3, 95.4, 99.7]


def test_distribution_moments():
    p = np.array([[0.0, 0.5, 0.5, 0.0], [1.0, 0.0, 0.0, 0.0], [0.25] * 4])
    mean, var = depth_moments_np(p, CENTRES)
    np.testing.assert_allclose(mean, [5.0, 2.0, 5.0])
    np.testing.assert_allclose(var, [1.0, 0.0, 5.0])  # uniform over 2,4,6,8: var 5


def test_bin_index_edges():
    # bin i covers [1 + 2i, 3 + 2i); d_max belongs to the last bin
    np.testing.assert_array_equal(du.bin_index([1.0, 2.99, 3.0, 8.5, 9.0], RANGE, 4),
                                  [0, 0, 1, 3, 3])


def test_categorical_nll_is_density_per_metre():
    t = np.array([1.5, 4.0, 9.0])
    uniform = np.full((3, 4), 0.25)
    # a uniform categorical is the uniform density 1 / 8 m over the range
    np.testing.assert_allclose(du.categorical_nll(uniform, t, RANGE), math.log(8.0))
    one_hot = np.zeros((3, 4))
    one_hot[[0, 1, 2], [0, 1, 3]] = 1.0  # each in the bin of its target
    np.testing.assert_allclose(du.categorical_nll(one_hot, t, RANGE), math.log(2.0))
    wrong = np.roll(one_hot, 1, axis=1)  # zero probability: floored, finite and large
    nll = du.categorical_nll(wrong, t, RANGE)
    assert np.isfinite(nll).all() and (nll > 25).all()


def test_gaussian_nll():
    nll = du.gaussian_nll(np.array([3.0, 5.0]), np.array([3.0, 3.0]), np.array([4.0, 4.0]))
    np.testing.assert_allclose(nll, [0.5 * math.log(2 * math.pi * 4.0),
                                     0.5 * math.log(2 * math.pi * 4.0) + 0.5])
    assert np.isfinite(du.gaussian_nll(np.array([3.0]), np.array([3.0]), np.array([0.0])))


def test_coverage_and_weights():
    t = np.zeros(4)
    mean = np.array([0.4, 0.9, 1.5, 2.5])
    sigma = np.ones(4)
    cov = du.coverage(t, mean, sigma, (0.5, 1.0, 2.0, 3.0))
    assert cov == {0.5: 0.25, 1.0: 0.5, 2.0: 0.75, 3.0: 1.0}
    cov_w = du.coverage(t, mean, sigma, (0.5,), weights=np.array([1.0, 0.0, 0.0, 1.0]))
    assert cov_w == {0.5: 0.5}


def test_sparsification_hand_computed():
    err = np.array([3.0, 1.0, 2.0])
    unc = np.array([1.0, 2.0, 3.0])  # most uncertain first: errors 2, 1, 3
    sp = du.sparsification(err, unc, fractions=(0.0, 1 / 3, 2 / 3))
    np.testing.assert_allclose(sp['curve'], [2.0, 2.0, 3.0])
    np.testing.assert_allclose(sp['oracle'], [2.0, 1.5, 1.0])
    # trapezoid over steps of 1/3: (0 + 0.5) / 2 / 3 + (0.5 + 2) / 2 / 3
    assert sp['ause'] == pytest.approx((0.25 + 1.25) / 3)
    assert sp['ause_random'] == pytest.approx((0.25 + 0.75) / 3)


def test_sparsification_oracle_zero_shuffled_positive():
    rng = np.random.default_rng(0)
    err = rng.exponential(1.0, 2000)
    assert du.sparsification(err, err)['ause'] == pytest.approx(0.0, abs=1e-12)
    shuffled = du.sparsification(err, rng.permutation(err))
    # a random order's expected curve is flat at the mean error: about ause_random
    assert shuffled['ause'] > 0.5 * shuffled['ause_random'] > 0


def test_lidar_feature_depths_median_and_spread():
    # identity camera: lidar2img = intrinsics f = 1, points straight ahead along +z
    k = np.eye(4)
    k[:2, :2] = 10.0 * np.eye(2)
    k[:2, 2] = [40.0, 20.0]  # principal point at image (40, 20)
    pts = np.array([[0.0, 0.0, 4.0], [0.0, 0.0, 6.0], [0.0, 0.0, 5.0], [0.0, 0.0, 9.0],
                    [0.0, 0.0, -3.0],  # behind the camera
                    [100.0, 0.0, 1.0]])  # outside the image
    lid = du.lidar_feature_depths(pts, k[None], np.eye(4)[None], (5, 10), (8.0, 8.0))
    assert lid.num_points == 6 and lid.num_points_kept == 4
    assert (lid.view.tolist(), lid.row.tolist(), lid.col.tolist()) == ([0], [2], [5])
    assert lid.depth.tolist() == [5.5] and lid.count.tolist() == [4]  # even count: mean of 5, 6
    assert lid.spread[0] == pytest.approx(np.std([4.0, 5.0, 6.0, 9.0]))


def test_metrics_by_distance_bins():
    t = np.array([2.0, 5.0, 8.5])
    probs = np.full((3, 4), 0.25)
    m = du.metrics_by_distance(t, t, np.ones(3), probs, RANGE, distance_bins=(0, 4, 8, 20, 30))
    assert list(m) == ['all', '0-4 m', '4-8 m', '8-20 m', '20-30 m']
    assert [m[k]['n_pixels'] for k in m] == [3, 1, 1, 1, 0]
    assert m['all']['abs_rel'] == 0.0 and m['20-30 m']['abs_rel'] is None
    with pytest.raises(ValueError, match='increasing'):
        du.metrics_by_distance(t, t, np.ones(3), probs, RANGE, distance_bins=(0, 0))


def test_load_lidar_points_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match='nope.bin'):
        du.load_lidar_points(str(tmp_path / 'nope.bin'))
    path = tmp_path / 'bad.bin'
    np.arange(7, dtype=np.float32).tofile(path)
    with pytest.raises(ValueError, match='multiple of load_dim=5'):
        du.load_lidar_points(str(path), 5)
    np.arange(10, dtype=np.float32).tofile(path)
    np.testing.assert_array_equal(du.load_lidar_points(str(path), 5),
                                  [[0, 1, 2], [5, 6, 7]])


def test_resolve_lidar_path_names_missing_key():
    with pytest.raises(KeyError, match="lidar_points\\['lidar_path'\\]"):
        du.resolve_lidar_path(dict(token='t0'), '/data/samples/LIDAR_TOP')
    assert du.resolve_lidar_path(dict(lidar_points=dict(lidar_path='a.bin')), '/d') == '/d/a.bin'


def test_model_without_a_view_transformer_aux_is_refused():
    import torch

    with pytest.raises(AttributeError, match='has no predict_with_aux and view_transform'):
        du.collect_lidar_pairs(torch.nn.Linear(2, 2), [])
