"""GaussianLSSSeededSampler + SeededSamplesMixin: a sample's random draws are a function of
(seed, epoch, index), whichever process loads it, and the caller's generators are untouched."""
from __future__ import annotations

import pickle
import random

import numpy as np
import torch
from mmengine.dataset import BaseDataset

from projects.GaussianLSS.gaussianlss.datasets.seeded_samples import (GaussianLSSSeededSampler,
                                                                       SeededIndex,
                                                                       SeededSamplesMixin,
                                                                       derive_seed)


class _Draws(SeededSamplesMixin, BaseDataset):
    """Each sample is the draws of the three global generators."""

    def __init__(self, n: int = 5) -> None:
        self.n = n
        super().__init__(serialize_data=False, lazy_init=False)

    def load_data_list(self):
        return [dict(i=i) for i in range(self.n)]

    def prepare_data(self, idx):
        return (idx, random.random(), float(np.random.rand()), float(torch.rand(())))


def _epoch(sampler, dataset, epoch):
    sampler.set_epoch(epoch)
    return [dataset[i] for i in sampler]


def test_draws_follow_seed_epoch_and_index_only():
    ds = _Draws()
    sampler = GaussianLSSSeededSampler(ds, shuffle=True, seed=3)
    first = _epoch(sampler, ds, 0)
    np.random.seed(123)  # what the caller's generators hold does not matter ...
    again = _epoch(GaussianLSSSeededSampler(ds, shuffle=True, seed=3), ds, 0)
    assert again == first
    state = np.random.get_state()[1].copy()
    _epoch(sampler, ds, 0)
    assert np.array_equal(np.random.get_state()[1], state)  # ... and it is left as it was
    # another epoch: other order and other draws for the same index
    by_index = {d[0]: d[1:] for d in first}
    other = {d[0]: d[1:] for d in _epoch(sampler, ds, 1)}
    assert by_index.keys() == other.keys() and all(by_index[k] != other[k] for k in by_index)
    # a plain int index loads with the caller's generators, as without the mixin
    np.random.seed(0)
    a = ds[2][2]
    np.random.seed(0)
    assert ds[2][2] == a != by_index[2][1]


def test_indices_pickle_and_skip_next():
    ds = _Draws(6)
    sampler = GaussianLSSSeededSampler(ds, shuffle=True, seed=0)
    sampler.set_epoch(4)
    full = list(sampler)
    assert all(type(i) is SeededIndex and i.sample_seed == derive_seed(0, 4, int(i))
               for i in full)
    back = pickle.loads(pickle.dumps(full))  # the index queue to the worker processes
    assert [(int(i), i.sample_seed) for i in back] == [(int(i), i.sample_seed) for i in full]
    sampler.skip_next(4)
    assert list(sampler) == full[4:]  # one epoch only
    assert list(sampler) == full
