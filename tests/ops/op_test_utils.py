"""Helpers shared by the op test modules of this folder."""
from __future__ import annotations

import torch

from ops import rasterize_bev_gaussians


def assert_same_bits_across_thread_counts(means, covs, feats, opac, batch_ids, batch_size,
                                          height, width, cot, thread_counts) -> None:
    """Forward output and the four input gradients (against cotangent ``cot``) must be
    bit-identical for every intra-op thread count in ``thread_counts``."""
    threads = torch.get_num_threads()
    results = []
    try:
        for n in thread_counts:
            torch.set_num_threads(n)
            leaves = [t.clone().requires_grad_() for t in (means, covs, feats, opac)]
            out = rasterize_bev_gaussians(*leaves, batch_ids, batch_size, height, width)
            results.append([out] + list(torch.autograd.grad(out, leaves, cot)))
    finally:
        torch.set_num_threads(threads)
    for got in results[1:]:
        for a, r in zip(got, results[0]):
            assert torch.equal(a, r)
