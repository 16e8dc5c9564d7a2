"""geometry.bev_pixel_centers (torch) against BEVGrid.pixel_centers (numpy)."""
import numpy as np
import pytest

from projects.GaussianLSS.gaussianlss.geometry import BEVGrid, bev_pixel_centers


def test_the_torch_pixel_centres_are_the_grids():
    grid = BEVGrid((-51.2, -30.0, 51.2, 30.0), 0.8)
    xs, ys = bev_pixel_centers(grid.bev_range, grid.resolution, grid.shape)
    assert xs.shape == (grid.width, ) and ys.shape == (grid.height, )
    centres = grid.pixel_centers()  # (H, W, 2) (x, y)
    np.testing.assert_allclose(centres[0, :, 0], xs.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(centres[:, 0, 1], ys.numpy(), rtol=0, atol=1e-12)
    assert xs[0].item() == pytest.approx(-50.8) and ys[-1].item() == pytest.approx(29.6)
