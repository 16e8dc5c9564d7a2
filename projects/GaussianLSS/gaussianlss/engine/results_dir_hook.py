"""Put the detection submission (``results_nusc.json``) in the run's work dir, under any runner.

``NuScenesMetric`` writes its submission under ``jsonfile_prefix``; left at ``None`` it uses a
temporary folder that it deletes after evaluating. A prefix written into the config can only
be a fixed path, so it cannot follow ``--work-dir`` of mmdet3d's own ``tools/test.py`` or
``mim test``. This hook fills the prefix from ``runner.work_dir`` when the loop starts, which
every runner built from the config does. The default runtime registers it as
``default_hooks.results_dir`` (a key of the ``default_hooks`` dict, so that a config that sets
its own ``custom_hooks`` list keeps it).
"""
from __future__ import annotations

import os.path as osp

from mmdet3d.registry import HOOKS
from mmengine.hooks import Hook
from mmengine.logging import print_log

__all__ = ['GaussianLSSResultsDirHook', 'metrics_of']


def metrics_of(loop) -> list:
    """The metrics of a val/test loop's evaluator ([] without a loop)."""
    evaluator = getattr(loop, 'evaluator', None)
    return list(getattr(evaluator, 'metrics', None) or [])


@HOOKS.register_module()
class GaussianLSSResultsDirHook(Hook):
    """Point every metric whose ``jsonfile_prefix`` is unset at ``<work_dir>/<subdir>``.

    A metric qualifies when it has a ``jsonfile_prefix`` attribute (``NuScenesMetric`` and its
    subclasses); a prefix set in the config or with ``--cfg-options`` stays. The submission
    of ``NuScenesMetric`` then lands at
    ``<work_dir>/results/pred_instances_3d/results_nusc.json``.

    Args:
        subdir: folder under the work dir (an absolute path is used as is).
    """

    priority = 'VERY_HIGH'  # before anything that could read the prefix

    def __init__(self, subdir: str = 'results') -> None:
        if not subdir:
            raise ValueError('GaussianLSSResultsDirHook: subdir must not be empty')
        self.subdir = subdir

    def _fill(self, runner, loop) -> None:
        prefix = osp.join(runner.work_dir, self.subdir)
        for metric in metrics_of(loop):
            if hasattr(metric, 'jsonfile_prefix') and metric.jsonfile_prefix is None:
                metric.jsonfile_prefix = prefix
                print_log(f'{type(metric).__name__} writes its results under {prefix}',
                          logger='current')

    def before_val(self, runner) -> None:
        self._fill(runner, runner.val_loop)

    def before_test(self, runner) -> None:
        self._fill(runner, runner.test_loop)
