"""Per-sample random streams: each training sample's augmentation is a function of
(seed, epoch, sample index), not of which worker process loads it or of what ran before.

Why: the pipeline transforms draw from the global generators (``np.random`` in
``GaussianLSSImageAug``/``GaussianLSSBEVAug``; Python ``random`` and torch where a transform
uses them). Those draws happen in the data-loader worker processes, which mmengine seeds once
from ``seed + worker_id + rank`` and which carry their state from epoch to epoch with
``persistent_workers``. A run resumed from a checkpoint starts fresh workers, so its
augmentation stream repeats from the start instead of going on where the killed run was, and
the weights drift from an uninterrupted run's.

How:

* :class:`GaussianLSSSeededSampler` (mmengine's ``DefaultSampler``: the same shuffle, from
  ``seed + epoch``, and the same rank split) yields each index as a :class:`SeededIndex`, an
  ``int`` that carries ``derive_seed(seed, epoch, index)``. It can also start an epoch part way
  (:meth:`~GaussianLSSSeededSampler.skip_next`), which the train loop uses to resume from a
  mid-epoch checkpoint (``engine/exact_resume.py``).
* :class:`SeededSamplesMixin` (a base of ``GaussianLSSNuScenesDataset``) runs ``__getitem__``
  of a :class:`SeededIndex` with Python ``random``, numpy's global generator and torch's CPU
  generator seeded from the index's seed, and puts the caller's generator states back
  afterwards (with ``num_workers=0`` the pipeline runs in the main process).

A plain ``int`` index (any other sampler, the val/test loaders) loads as before. A dataset
wrapper that maps indices to new ``int`` (``ConcatDataset``, ``ClassBalancedDataset``) drops
the seed; the sampler warns when its dataset does not take seeded indices.
"""
from __future__ import annotations

import contextlib
import hashlib
import logging
import random
from typing import Iterator

import numpy as np
import torch
from mmengine.dataset import DefaultSampler
from mmengine.logging import print_log

from mmdet3d.registry import DATA_SAMPLERS

__all__ = ['derive_seed', 'seed_everything', 'sample_rngs', 'SeededIndex',
           'SeededSamplesMixin', 'GaussianLSSSeededSampler']


def derive_seed(*keys) -> int:
    """A 32-bit seed (what ``np.random.seed`` accepts) from a hash of ``keys``, e.g.
    ``(seed, epoch, index)``: the same keys give the same seed on every machine and run."""
    digest = hashlib.sha256(repr(tuple(keys)).encode()).digest()
    return int.from_bytes(digest[:4], 'little')


def seed_everything(seed: int) -> None:
    """Seed Python ``random``, numpy's global generator and torch (CPU and every CUDA device)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@contextlib.contextmanager
def sample_rngs(seed: int):
    """Python ``random``, numpy's global generator and torch's CPU generator seeded with
    ``seed`` inside the block; their previous states are restored after it."""
    states = random.getstate(), np.random.get_state(), torch.get_rng_state()
    random.seed(seed)
    np.random.seed(seed)
    torch.default_generator.manual_seed(seed)
    try:
        yield
    finally:
        random.setstate(states[0])
        np.random.set_state(states[1])
        torch.set_rng_state(states[2])


class SeededIndex(int):
    """A dataset index that carries the seed of its sample's random draws."""

    sample_seed: int

    def __new__(cls, index: int, sample_seed: int) -> 'SeededIndex':
        obj = super().__new__(cls, index)
        obj.sample_seed = int(sample_seed)
        return obj

    def __reduce__(self):  # through the data loader's index queue to the workers
        return SeededIndex, (int(self), self.sample_seed)

    def __repr__(self) -> str:
        return f'SeededIndex({int(self)}, sample_seed={self.sample_seed})'


class SeededSamplesMixin:
    """Dataset mixin (before the dataset class in the bases): ``dataset[SeededIndex]`` draws
    its random augmentation from the index's seed (see the module docstring). mmengine's
    re-fetch of another sample after a failed one happens inside, so it is seeded too."""

    takes_seeded_indices = True

    def __getitem__(self, idx):
        seed = getattr(idx, 'sample_seed', None)
        if seed is None:
            return super().__getitem__(idx)
        with sample_rngs(seed):
            return super().__getitem__(int(idx))


@DATA_SAMPLERS.register_module()
class GaussianLSSSeededSampler(DefaultSampler):
    """``DefaultSampler`` whose indices carry per-sample seeds, and that can start an epoch
    part way.

    The seed of index ``i`` in epoch ``e`` is ``derive_seed(seed, e, i)``: independent of the
    number of workers and ranks, of ``persistent_workers`` and of restarts. ``seed`` is the
    sampler's (the Runner passes ``randomness.seed``); the epoch comes from ``set_epoch``
    (``DistSamplerSeedHook`` calls it before every epoch).

    Args:
        dataset, shuffle, seed, round_up: as ``DefaultSampler``.
    """

    def __init__(self, dataset, shuffle: bool = True, seed: int | None = None,
                 round_up: bool = True) -> None:
        super().__init__(dataset, shuffle=shuffle, seed=seed, round_up=round_up)
        self._skip = 0
        if not getattr(dataset, 'takes_seeded_indices', False):
            print_log(f'GaussianLSSSeededSampler: {type(dataset).__name__} does not take seeded '
                      'indices (SeededSamplesMixin); its augmentation follows the worker '
                      'processes\' generators and a resumed run will not repeat it exactly',
                      logger='current', level=logging.WARNING)

    def skip_next(self, num_indices: int) -> None:
        """Leave out the first ``num_indices`` indices of this rank in the next epoch's
        iteration only (the samples a mid-epoch checkpoint has already trained)."""
        self._skip = int(num_indices)

    def __iter__(self) -> Iterator[int]:
        skip, self._skip = self._skip, 0
        indices = list(super().__iter__())[skip:]
        return iter([SeededIndex(i, derive_seed(self.seed, self.epoch, i)) for i in indices])
