"""GaussianLSSCBGSDataset: mmdet3d's class-balanced sampling, with absent classes left out, its
own seeded draws and the sampler's per-sample seeds passed through."""
from __future__ import annotations

import contextlib
import logging
import random
from collections import Counter

import numpy as np
import pytest
from mmdet3d.datasets.dataset_wrappers import CBGSDataset
from mmengine.dataset import BaseDataset
from mmengine.logging import MMLogger

from projects.GaussianLSS.gaussianlss.datasets.class_balanced import GaussianLSSCBGSDataset
from projects.GaussianLSS.gaussianlss.datasets.seeded_samples import (
    GaussianLSSSeededSampler, SeededSamplesMixin)

CLASSES = ('car', 'bus', 'trailer')


class _Frames(SeededSamplesMixin, BaseDataset):
    """Frame i holds the classes ``labels[i]``; a sample is (index, a draw of numpy)."""

    METAINFO = dict(classes=CLASSES)

    def __init__(self, labels) -> None:
        self.labels = [set(x) for x in labels]
        super().__init__(serialize_data=False, lazy_init=False)

    def load_data_list(self):
        return [dict(i=i) for i in range(len(self.labels))]

    def get_cat_ids(self, idx):
        return self.labels[idx]

    def prepare_data(self, idx):
        return idx, float(np.random.rand())


@contextlib.contextmanager
def mmengine_warnings():
    """The warnings mmengine's current logger emits inside the block (a list)."""
    messages: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record):
            messages.append(record.getMessage())

    logger, handler = MMLogger.get_current_instance(), Collect(level=logging.WARNING)
    logger.addHandler(handler)
    try:
        yield messages
    finally:
        logger.removeHandler(handler)


# cars in every frame, buses in two, trailers in one
LABELS = [{0}, {0, 1}, {0}, {0, 1, 2}, {0}, {0}, {0}, {0}]


def _counts(ds):
    per_class = Counter()
    for i in ds.sample_indices:
        per_class.update(ds.dataset.get_cat_ids(i))
    return per_class


def test_balances_classes_as_upstream_from_its_own_seed():
    ds = GaussianLSSCBGSDataset(_Frames(LABELS), seed=1)
    # D = 8 + 2 + 1 = 11 class-frames, 3 classes: each class draws int(11 / 3) = 3 frames
    assert len(ds) == 9
    drawn = Counter(ds.sample_indices)
    assert set(drawn) <= set(range(8)) and drawn[3] >= 3  # the trailer frame, 3 times at least
    assert _counts(ds)[2] >= 3 and _counts(ds)[1] >= 6  # the rare classes are repeated
    # upstream draws the same number per class (from numpy's global generator)
    np.random.seed(0)
    assert len(CBGSDataset(_Frames(LABELS))) == 9
    # the draws do not depend on numpy's global generator, only on the seed
    np.random.seed(123)
    assert GaussianLSSCBGSDataset(_Frames(LABELS), seed=1).sample_indices == ds.sample_indices
    assert any(GaussianLSSCBGSDataset(_Frames(LABELS), seed=s).sample_indices
               != ds.sample_indices for s in (2, 3, 4))


def test_a_class_without_frames_is_left_out_with_a_warning():
    labels = [{0}, {0, 1}, {0}, {0}]  # no trailer
    with pytest.raises(ZeroDivisionError):  # what upstream does
        CBGSDataset(_Frames(labels))
    with mmengine_warnings() as warnings:
        ds = GaussianLSSCBGSDataset(_Frames(labels))
    assert any("no training frame holds ['trailer']" in w for w in warnings), warnings
    # D = 4 + 1 = 5, the share stays 1/3: int(5 / 3) = 1 draw for each present class
    assert len(ds) == 2 and 1 in ds.sample_indices


def test_no_class_at_all_is_an_error_that_says_so():
    with pytest.raises(ValueError, match='no frame of the wrapped _Frames holds a box'):
        GaussianLSSCBGSDataset(_Frames([set(), {-1}]))


def test_the_samplers_seeds_reach_the_frames():
    ds = GaussianLSSCBGSDataset(_Frames(LABELS), seed=0)
    assert ds.takes_seeded_indices
    sampler = GaussianLSSSeededSampler(ds, shuffle=True, seed=5)
    sampler.set_epoch(0)
    first = [ds[i] for i in sampler]
    random.seed(9)
    np.random.seed(9)  # the caller's generators do not matter
    again = [ds[i] for i in sampler]
    assert first == again
    assert [f[0] for f in first] == [ds.sample_indices[int(i)] for i in sampler]
    # the same frame drawn at two positions of the epoch gets two different augmentations
    by_frame = {}
    for frame, draw in first:
        by_frame.setdefault(frame, set()).add(draw)
    assert any(len(d) > 1 for d in by_frame.values())


def test_the_sampler_warns_about_a_dataset_without_seeded_indices():
    """A wrapper that drops the seeds (upstream's CBGSDataset) gets the sampler's warning (which
    once raised a TypeError from logging instead)."""
    np.random.seed(0)
    upstream = CBGSDataset(_Frames(LABELS))
    with mmengine_warnings() as warnings:
        GaussianLSSSeededSampler(upstream, seed=0)
    assert any('CBGSDataset does not take seeded indices' in w for w in warnings), warnings
