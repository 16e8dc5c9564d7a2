"""tools/misc/visualize.py and tools/misc/browse_dataset.py on the tiny synthetic set, and the
drawing functions they share (display flip, opacity tint, ellipses, box projection)."""
from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest


def _tool(name: str):
    return importlib.import_module(f'tools.{name}')


def _read(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path))
    assert img is not None, f'{path} is not a readable PNG'
    return img


def test_bev_panel_puts_forward_up():
    from projects.GaussianLSS.gaussianlss.visualization import bev_panel

    prob = np.zeros((8, 8), np.float32)
    prob[7, 2] = 1.0  # last row = largest y = forward
    pic = bev_panel(prob, size=80)
    ys, xs = np.nonzero(pic[..., 0])
    assert ys.max() < 10 and 20 <= xs.min() and xs.max() < 30


def test_tint_low_opacity_tints_only_masked_feature_pixels():
    from projects.GaussianLSS.gaussianlss.visualization import tint_low_opacity

    img = np.full((16, 32, 3), 100, np.uint8)
    op = np.ones((2, 4), np.float32)
    op[1, 3] = 0.001  # the bottom-right 8x8 block
    out = tint_low_opacity(img, op, threshold=0.01)
    assert (out[:8] == 100).all() and (out[:, :24] == 100).all()
    assert (out[8:, 24:] != 100).any(axis=-1).all()


def test_gaussian_ellipse_lies_where_the_gaussian_is():
    from projects.GaussianLSS.gaussianlss.visualization import gaussian_ellipse_panel

    base = np.zeros((100, 100, 3), np.uint8)
    # a Gaussian elongated along x (columns) at u = 30, v = 80 (forward: near the top)
    pic = gaussian_ellipse_panel(base, (100, 100), np.array([[30.0, 80.0]]),
                                 np.array([[100.0, 0.0, 4.0]]), nsigma=1.0)
    ys, xs = np.nonzero(pic[..., 1])
    assert abs(ys.mean() - 20) < 1.5 and abs(xs.mean() - 30) < 1.5
    assert xs.max() - xs.min() == pytest.approx(20, abs=2)  # 2 x 1 sigma = 2 x 10 px
    assert ys.max() - ys.min() == pytest.approx(4, abs=2)


def test_projected_box_lands_on_its_pixels():
    from projects.GaussianLSS.gaussianlss.geometry import project_points_np
    from projects.GaussianLSS.gaussianlss.visualization import draw_projected_boxes

    k = np.array([[100.0, 0, 50, 0], [0, 100.0, 50, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    lidar2cam = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    corners = np.array([[x, 10.0 + y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    uv, depth = project_points_np(corners, (k @ lidar2cam)[None], np.eye(4)[None])
    pic = draw_projected_boxes(np.zeros((100, 100, 3), np.uint8), uv.reshape(1, 8, 2),
                               depth.reshape(1, 8))
    ys, xs = np.nonzero(pic[..., 1])
    # the near face spans u, v in 50 +- 100 / 9, the far one 50 +- 100 / 11
    assert xs.min() == pytest.approx(50 - 100 / 9, abs=1.5)
    assert xs.max() == pytest.approx(50 + 100 / 9, abs=1.5)
    assert ys.min() == pytest.approx(50 - 100 / 9, abs=1.5)


def test_visualize_writes_one_png_per_sample(tiny_cfg, random_checkpoint, tmp_path, capsys):
    written = _tool('misc.visualize').main([str(tiny_cfg), str(random_checkpoint), '--out-dir',
                                            str(tmp_path), '--num-samples', '2', '--ellipses',
                                            '--max-ellipses', '50', '--cfg-options',
                                            'val_dataloader.dataset.indices=2'])
    assert len(written) == 2 and len(set(written)) == 2
    for path in written:
        img = _read(path)
        # cameras 3 x 256 wide + 2 BEV panels; two rows (cameras, depth uncertainty)
        assert img.shape[1] > 3 * 256 and img.shape[0] > 2 * 96
        assert img.std() > 10
        # the ellipses are drawn in green on the second row's BEV panel
        bottom = img[img.shape[0] // 2:, 3 * 256:]
        green = (bottom[..., 1] > 80) & (bottom[..., 0] < 60) & (bottom[..., 2] < 60)
        assert green.sum() > 50
    # tinting every feature pixel (threshold 1.0) changes the camera panel
    tinted = _tool('misc.visualize').main([str(tiny_cfg), str(random_checkpoint), '--out-dir',
                                           str(tmp_path / 'tint'), '--num-samples', '1',
                                           '--tint-threshold', '1.0'])
    a, b = _read(written[0]), _read(tinted[0])
    cams_a, cams_b = a[20:100, :768].astype(int), b[20:100, :768].astype(int)
    assert np.abs(cams_a - cams_b).mean() > 10
    # magenta tint: red and blue above green
    assert (cams_b[..., 0] + cams_b[..., 2] - 2 * cams_b[..., 1]).mean() > 50


def test_browse_dataset_draws_targets_and_boxes(tiny_cfg, tmp_path):
    written = _tool('misc.browse_dataset').main([str(tiny_cfg), '--split', 'train',
                                                 '--indices', '0', '--out-dir', str(tmp_path),
                                                 '--cfg-options',
                                                 'train_dataloader.dataset.indices=3'])
    assert len(written) == 1
    img = _read(written[0])
    assert img.shape[1] > 3 * 256 and img.shape[0] > 2 * 96 and img.std() > 10
    # the BEV panels (right of the cameras) show targets and box outlines
    bev = img[20:, 3 * 256 + 4:]
    assert (bev.max(axis=-1) > 100).mean() > 0.005
    with pytest.raises(IndexError, match='outside'):
        _tool('misc.browse_dataset').main([str(tiny_cfg), '--indices', '99', '--out-dir',
                                           str(tmp_path)])


def test_quickstart_picture_uses_the_shared_drawing(tiny_cfg, random_checkpoint, tmp_path):
    from types import SimpleNamespace

    from projects.GaussianLSS.gaussianlss_tools import tool_utils
    cfg = tool_utils.load_config(tiny_cfg)
    model = tool_utils.build_model(cfg, str(random_checkpoint))
    runner = SimpleNamespace(model=model, test_dataloader=tool_utils.build_loader(cfg, 'test'))
    _tool('quickstart').save_picture(runner, tmp_path / 'quickstart.png')
    img = _read(tmp_path / 'quickstart.png')
    assert img.shape[1] > 3 * 256 and img.shape[0] > 2 * 96 and img.std() > 10
