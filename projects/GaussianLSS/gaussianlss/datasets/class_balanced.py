"""Class-balanced grouping and sampling (CBGS, Zhu et al. 2019) for small or partial splits.

mmdet3d's ``CBGSDataset`` repeats the frames of each class until every class holds the same
share of the epoch: class ``c``, present in ``n_c`` frames, gets ``D / K`` draws (with
replacement) from its frames, where ``D = sum_c n_c`` counts a frame once per class it holds
and ``K`` is the number of classes. :class:`GaussianLSSCBGSDataset` is that wrapper with
three differences, which matter on the synthetic worlds and on nuScenes-mini:

* a class that no training frame holds is left out of the balancing (upstream divides by its
  zero share: ``ZeroDivisionError``), with a warning that names it; the other classes get the
  draws upstream gives them;
* the draws come from their own generator (``seed``), not numpy's global one, so the epoch's
  frames do not depend on what else ran before the dataset was built;
* the per-sample seeds of ``GaussianLSSSeededSampler`` pass through to the wrapped dataset
  (``SeededSamplesMixin``), so a resumed run repeats the augmentation of an uninterrupted one.
"""
from __future__ import annotations

import logging
from typing import List

import numpy as np
from mmdet3d.datasets.dataset_wrappers import CBGSDataset
from mmdet3d.registry import DATASETS
from mmengine.logging import print_log

from .seeded_samples import SeededIndex

__all__ = ['GaussianLSSCBGSDataset']


@DATASETS.register_module()
class GaussianLSSCBGSDataset(CBGSDataset):
    """``CBGSDataset`` that skips absent classes, draws from ``seed`` and keeps sample seeds.

    Args:
        dataset: the dataset to balance (config or instance); it must have ``get_cat_ids``.
        seed: seed of the class draws (fixed: the same epoch composition on every run).
        lazy_init: as ``CBGSDataset``.
    """

    def __init__(self, dataset, seed: int = 0, lazy_init: bool = False) -> None:
        self.seed = int(seed)
        super().__init__(dataset, lazy_init=lazy_init)

    def _get_sample_indices(self, dataset) -> List[int]:
        classes = list(self.metainfo['classes'])
        class_frames: list[list[int]] = [[] for _ in classes]
        for idx in range(len(dataset)):
            for cat_id in dataset.get_cat_ids(idx):
                if cat_id != -1:  # -1: a box of no listed class
                    class_frames[cat_id].append(idx)
        duplicated = sum(len(frames) for frames in class_frames)
        if duplicated == 0:
            raise ValueError(f'{type(self).__name__}: no frame of the wrapped '
                             f'{type(dataset).__name__} holds a box of the classes {classes}; '
                             'nothing to balance')
        absent = [name for name, frames in zip(classes, class_frames) if not frames]
        if absent:
            print_log(f'{type(self).__name__}: no training frame holds {absent}; those classes '
                      'are left out of the balancing', logger='current', level=logging.WARNING)
        rng = np.random.RandomState(self.seed)
        share = 1.0 / len(classes)
        indices: list[int] = []
        for frames in class_frames:
            if frames:
                ratio = share / (len(frames) / duplicated)
                indices += rng.choice(frames, int(len(frames) * ratio)).tolist()
        print_log(f'{type(self).__name__}: {len(dataset)} frames -> {len(indices)} samples an '
                  'epoch (frames per class: '
                  + ', '.join(f'{n} {len(f)}' for n, f in zip(classes, class_frames)) + ')',
                  logger='current')
        return indices

    @property
    def takes_seeded_indices(self) -> bool:
        """Whether the sampler's per-sample seeds reach the samples (the wrapped dataset's)."""
        return bool(getattr(self.dataset, 'takes_seeded_indices', False))

    def __getitem__(self, idx: int) -> dict:
        if not self._fully_initialized:
            self.full_init()
        ori_index = self._get_ori_dataset_idx(int(idx))
        seed = getattr(idx, 'sample_seed', None)
        if seed is not None and self.takes_seeded_indices:
            ori_index = SeededIndex(ori_index, seed)
        return self.dataset[ori_index]
