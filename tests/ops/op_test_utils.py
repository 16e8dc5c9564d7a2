"""Helpers shared by the op test modules of this folder."""
from __future__ import annotations

import math

import torch

from gaussianlss_ops import rasterize_bev_gaussians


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


# ------------------------------------------------------------------------------------------
# Hostile inputs (the fuzz tests of the CPU kernel and of the emulated CUDA kernels)


def hostile_gaussians(gen: torch.Generator, batch: int, height: int, width: int, channels: int,
                      dtype: torch.dtype, max_per_sample: int = 8):
    """``batch`` small cases, one per sample: 0 to ``max_per_sample - 1`` Gaussians each
    (about 10% of the samples empty), every one drawn from a mix of hostile kinds, all
    inside the op's value contract (finite means and covs, opacities in [0, 1]).

    Means: anywhere over the grid and 3 px around it, exactly on pixel centres, exactly on
    pixel edges, or far off the grid (1e1 to 1e30 px, either sign). Covariances: rotated
    with eigenvalues 1e-3 to 1e3 px^2; near-isotropic huge (1e3 to 1e30) or tiny (1e-30 to
    1e-3); axis-aligned with independent eigenvalues over 1e-30 to 1e30 (no cancellation
    in det or d^T conic d); rotated and nearly singular (condition number up to 1e12); or
    exactly degenerate (det = 0, det < 0, zero, a negative variance). Opacities: uniform,
    exactly 0, exactly 1 (alpha clamped to exactly 0.99 wherever g > 0.99), or 0.995;
    exactly 1/255 only on a pixel centre with a moderate
    covariance (there g = 1 exactly, elsewhere g < 1 by far more than an exp's last bit, so
    the 1/255 cut is decided alike by every exp implementation). About 15% of the Gaussians
    are exact copies of their predecessor in the same sample (ties in the opacity order).

    Returns ``(means, covs, features, opacities, batch_ids, condition)``; the last is the
    (N,) float64 condition number of each covariance (inf for the degenerate ones and for
    eigenvalues outside [1e-12, 1e12] px^2). Where eps * condition is not small, the
    gradients with respect to the mean and covariance are dominated by rounding in any
    implementation (the conic alone is that inaccurate), so only their finiteness (and the
    feature gradients) can be compared.
    """
    f64 = torch.float64
    counts = torch.randint(0, max_per_sample, (batch,), generator=gen)
    counts[torch.rand(batch, generator=gen) < 0.1] = 0
    batch_ids = torch.repeat_interleave(torch.arange(batch), counts)
    n = int(batch_ids.numel())

    def rand(*shape):
        return torch.rand(*shape, generator=gen, dtype=f64)

    def pick(k):
        return torch.randint(0, k, (n,), generator=gen)

    where_kind = pick(4)
    means = rand(n, 2) * torch.tensor([width + 6.0, height + 6.0], dtype=f64) - 3.0
    centre = where_kind == 1
    means[centre] = torch.floor(means[centre]) + 0.5
    means[where_kind == 2] = torch.floor(means[where_kind == 2])
    far = (10.0 ** (1 + 29 * rand(n, 2))) * torch.where(rand(n, 2) < 0.5, -1.0, 1.0)
    means[where_kind == 3] = far[where_kind == 3]

    cov_kind = pick(6)
    log_e = -3 + 6 * rand(n, 2)                                       # rotated, moderate
    base = torch.where(rand(n) < 0.5, 3 + 27 * rand(n), -30 + 27 * rand(n))
    log_e = torch.where((cov_kind == 1)[:, None], base[:, None] + rand(n, 2), log_e)
    log_e = torch.where((cov_kind == 2)[:, None], -30 + 60 * rand(n, 2), log_e)
    singular = torch.stack([-6 + 12 * rand(n), torch.zeros(n, dtype=f64)], 1)
    log_e = torch.where((cov_kind == 3)[:, None], singular, log_e)
    log_e[cov_kind == 3, 1] = log_e[cov_kind == 3, 0] - 12 * rand(int((cov_kind == 3).sum()))
    eig = 10.0 ** log_e
    theta = torch.where(cov_kind == 2, torch.zeros(n, dtype=f64), math.pi * rand(n))
    c, s = torch.cos(theta), torch.sin(theta)
    a, b = eig[:, 0], eig[:, 1]
    covs = torch.stack([a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c], 1)
    covs[cov_kind == 2, 1] = 0.0
    degenerate = torch.tensor([[1.0, 1.0, 1.0], [1.0, 2.0, 1.0], [0.0, 0.0, 0.0],
                               [-1.0, 0.0, 2.0]], dtype=f64)
    deg = cov_kind == 5
    covs[deg] = degenerate[torch.randint(0, 4, (int(deg.sum()),), generator=gen)]
    condition = eig.amax(1) / eig.amin(1)
    condition[(cov_kind == 5) | (eig.amin(1) < 1e-12) | (eig.amax(1) > 1e12)] = math.inf

    opac = rand(n)
    o_kind = pick(5)
    opac[o_kind == 1] = 0.0
    opac[o_kind == 2] = 1.0
    # Not 0.99 or 0.9: with g within an exp's last bit of 1 (huge covariances), two (four)
    # copies leave T within that bit of the 1e-4 stop. 0.995 is clamped wherever g > 0.995.
    opac[o_kind == 3] = 0.995
    cut = (o_kind == 4) & centre & (cov_kind == 0)
    opac[cut] = 1.0 / 255.0

    features = torch.randn(n, channels, generator=gen, dtype=f64)
    dup = torch.nonzero((rand(n)[1:] < 0.15) & (batch_ids[1:] == batch_ids[:-1])).flatten() + 1
    for i in dup.tolist():  # in order, so that a run of copies copies one Gaussian
        for t in (means, covs, opac, features, condition):
            t[i] = t[i - 1]
    return (means.to(dtype), covs.to(dtype), features.to(dtype), opac.to(dtype), batch_ids,
            condition)
