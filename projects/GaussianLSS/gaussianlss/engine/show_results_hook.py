"""Draw every test sample's prediction against its ground truth (``tools/test.py --show-dir``).

mmdet3d's ``Det3DVisualizationHook`` draws through ``Det3DLocalVisualizer``, whose 3D views
need open3d; this hook draws with the plugin's OpenCV code instead
(:func:`..visualization.result_figure`): boxes in BEV for detection, the BEV maps for
segmentation, one PNG per sample.
"""
from __future__ import annotations

import os
import os.path as osp
from typing import Sequence

from mmdet3d.registry import HOOKS
from mmengine.hooks import Hook
from mmengine.logging import print_log

from .retained_gaussians_hook import find_view_transform

__all__ = ['GaussianLSSShowResultsHook']


@HOOKS.register_module()
class GaussianLSSShowResultsHook(Hook):
    """Write ``<out_dir>/<sample_idx>_<token>.png`` for every sample of the test loop.

    Args:
        out_dir: folder of the pictures (relative: to the working directory).
        score_thr: predicted boxes scoring below it are not drawn.
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres of the BEV box panel (None: the
            model's ``view_transform.bev_range``).
        cam_cols: cameras per row.
    """

    priority = 'LOW'

    def __init__(self, out_dir: str, score_thr: float = 0.1,
                 bev_range: Sequence[float] | None = None, cam_cols: int = 3) -> None:
        if not out_dir:
            raise ValueError('GaussianLSSShowResultsHook: out_dir must not be empty')
        if not 0.0 <= float(score_thr) <= 1.0:
            raise ValueError(f'GaussianLSSShowResultsHook: score_thr must be in [0, 1], got '
                             f'{score_thr}')
        if bev_range is not None and len(bev_range) != 4:
            raise ValueError('GaussianLSSShowResultsHook: bev_range must be (x_min, y_min, '
                             f'x_max, y_max), got {bev_range!r}')
        self.out_dir = out_dir
        self.score_thr = float(score_thr)
        self.bev_range = None if bev_range is None else tuple(float(v) for v in bev_range)
        self.cam_cols = int(cam_cols)
        self.written: list[str] = []

    def before_test(self, runner) -> None:
        if self.bev_range is None:
            vt = find_view_transform(runner.model)
            rng = getattr(vt, 'bev_range', None)
            # segmentation-only models need no box range; a detector without one is caught
            # by result_figure at its first sample
            self.bev_range = None if rng is None else tuple(float(v) for v in rng)
        os.makedirs(self.out_dir, exist_ok=True)
        self.written = []

    def after_test_iter(self, runner, batch_idx: int, data_batch=None,
                        outputs=None) -> None:
        import cv2

        from ..visualization import result_figure

        if not outputs:
            return
        imgs = (data_batch or {}).get('inputs', {}).get('img')
        if imgs is None:
            raise KeyError("GaussianLSSShowResultsHook: the test batch has no inputs['img'] "
                           '(the camera images to draw)')
        for i, sample in enumerate(outputs):
            pic = result_figure(sample, imgs[i], self.score_thr, self.bev_range,
                                cam_cols=self.cam_cols)
            meta = sample.metainfo
            idx = meta.get('sample_idx', batch_idx * len(outputs) + i)
            name = f"{int(idx):05d}_{str(meta.get('token', 'sample'))[:12]}.png"
            path = osp.join(self.out_dir, name)
            if not cv2.imwrite(path, pic):
                raise OSError(f'GaussianLSSShowResultsHook: could not write {path}')
            self.written.append(path)

    def after_test(self, runner) -> None:
        print_log(f'wrote {len(self.written)} pictures to {self.out_dir}', logger='current')
