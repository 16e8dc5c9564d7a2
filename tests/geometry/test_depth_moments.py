"""geometry.depth_moments (torch) and its numpy twin depth_moments_np: the same formula, the
same numbers."""
import numpy as np
import pytest
import torch

from projects.GaussianLSS.gaussianlss.geometry import depth_moments, depth_moments_np


@pytest.mark.parametrize('peak', [False, True])
def test_the_numpy_twin_matches_the_torch_moments(peak):
    gen = torch.Generator().manual_seed(0)
    b, n, d, f_h, f_w = 2, 3, 64, 4, 5
    logits = torch.randn(b, n, d, f_h, f_w, generator=gen, dtype=torch.float64)
    probs = (logits * (40.0 if peak else 1.0)).softmax(2)
    bins = torch.linspace(1.5, 60.5, d, dtype=torch.float64)
    mean, var = depth_moments(probs, bins)
    rows = probs.movedim(2, -1).reshape(-1, d).numpy()  # pixels as rows, as the analysis has them
    mean_np, var_np = depth_moments_np(rows, bins.numpy())
    np.testing.assert_allclose(mean_np, mean.reshape(-1).numpy(), rtol=1e-13, atol=0)
    np.testing.assert_allclose(var_np, var.reshape(-1).numpy(), rtol=1e-10, atol=1e-12)
    assert mean_np.dtype == var_np.dtype == np.float64


def test_moments_of_a_two_bin_distribution_and_the_shape_check():
    bins = torch.tensor([10.0, 20.0, 30.0], dtype=torch.float64)
    probs = torch.tensor([0.0, 0.25, 0.75], dtype=torch.float64).view(1, 1, 3, 1, 1)
    mean, var = depth_moments(probs, bins)
    assert mean.shape == var.shape == (1, 1, 1, 1)
    assert mean.item() == pytest.approx(27.5) and var.item() == pytest.approx(18.75)
    mean_np, var_np = depth_moments_np(probs.reshape(1, 3).numpy(), bins.numpy())
    assert mean_np[0] == pytest.approx(27.5) and var_np[0] == pytest.approx(18.75)
    with pytest.raises(ValueError, match='depth_probs must be'):
        depth_moments(probs.reshape(1, 3), bins)
