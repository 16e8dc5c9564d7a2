"""Pure-PyTorch reference of :func:`gaussianlss_ops.rasterize_bev_gaussians`.

It follows the op's definition literally (one dense ``(pixels, Gaussians)`` weight matrix per
pixel tile, ``cumprod`` for the transmittance) and is differentiable through autograd, with
every branch decision (footprint, 1/255 cut, clamp, ``T < 1e-4`` stop) taken under
``torch.no_grad`` so autograd sees exactly the "decisions held fixed" derivative the kernels
implement. It is the oracle of ``tests/ops``; it is not meant to be fast.

Memory: pixels are processed in ``tile x tile`` chunks, each with only the Gaussians whose
footprint box overlaps the chunk, and when a gradient is needed each chunk runs under
``torch.utils.checkpoint`` so that only its ``(P, C)`` output is kept for the backward. This
lets it run at the benchmark size (N = 10,080, C = 128, 200 x 200) in a few hundred MB.
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

# Mirrors ops/csrc/rasterize_bev_gaussians.h.
MAX_ALPHA = 0.99
MIN_ALPHA = 1.0 / 255.0
MIN_TRANSMITTANCE = 1e-4
FOOTPRINT_SIGMAS = 3.0

__all__ = ['rasterize_bev_gaussians_reference', 'reference_forward', 'check_values']


def _chunk(px: Tensor, py: Tensor, mu: Tensor, conic: Tensor, opac: Tensor, feats: Tensor,
           radius: Tensor, alpha_blend: bool) -> tuple[Tensor, Tensor]:
    """Composite the Gaussians (already in traversal order) onto a set of pixel centres.

    Args:
        px, py: (P,) pixel-centre coordinates, pixels.
        mu: (n, 2) means, pixels. conic: (n, 3) (A, B, Cc), 1/pixel^2.
        opac: (n,) opacities. feats: (n, C) features. radius: (n,) footprint half-size, pixels.
        alpha_blend: front-to-back compositing if True, plain weighted sum otherwise.

    Returns:
        (P, C) composited features and (P,) final transmittance.
    """
    dx = px[:, None] - mu[None, :, 0]
    dy = py[:, None] - mu[None, :, 1]
    a_, b_, c_ = conic[:, 0], conic[:, 1], conic[:, 2]
    zero = torch.zeros((), dtype=dx.dtype, device=dx.device)

    def power_of(dx, dy):
        # Same evaluation order as the kernels so that decisions agree bit for bit.
        return -0.5 * (a_ * dx * dx + 2 * b_ * dx * dy + c_ * dy * dy)

    with torch.no_grad():
        og = opac * torch.exp(power_of(dx, dy))
        keep = (dx.abs() <= radius) & (dy.abs() <= radius)
        keep &= og >= torch.tensor(MIN_ALPHA, dtype=og.dtype)  # False for a NaN o g too
        clamped = og > MAX_ALPHA
    # The differentiable branch sees only what the kernels compute: the kept pairs' offsets
    # (others get d = 0) and no exp at clamped pairs (alpha is the constant 0.99 there).
    # Otherwise a skipped pair whose d^T conic d overflows, or an exp(+inf) under the clamp,
    # would put 0 * inf = NaN into the backward of a Gaussian that the kernels treat as
    # finite.
    dxk, dyk = torch.where(keep, dx, zero), torch.where(keep, dy, zero)
    power = torch.where(clamped, zero, power_of(dxk, dyk))
    alpha = torch.where(clamped, torch.full((), MAX_ALPHA, dtype=dx.dtype, device=dx.device),
                        opac * torch.exp(power))
    a = torch.where(keep, alpha, zero)
    if alpha_blend:
        one_minus = 1 - a
        incl = torch.cumprod(one_minus, dim=1)  # T after each Gaussian, sequential product
        with torch.no_grad():
            # cumprod only drops at kept Gaussians, so "incl >= 1e-4" is exactly "before the
            # stop"; the Gaussian that would push T below 1e-4 and all later ones are out.
            comp = keep & (incl >= torch.tensor(MIN_TRANSMITTANCE, dtype=incl.dtype))
        excl = torch.cat([torch.ones_like(incl[:, :1]), incl[:, :-1]], dim=1)
        w = torch.where(comp, a * excl, torch.zeros((), dtype=a.dtype))
        with torch.no_grad():
            # final_T = T after the last composited Gaussian (1 when there is none).
            last = torch.where(comp, torch.arange(comp.shape[1], device=comp.device),
                               torch.full((), -1, device=comp.device)).amax(dim=1)
            final_t = torch.where(last >= 0,
                                  incl.gather(1, last.clamp(min=0)[:, None])[:, 0],
                                  torch.ones((), dtype=incl.dtype))
    else:
        w = a
        final_t = torch.ones(px.shape[0], dtype=a.dtype, device=a.device)
    return _weighted_sum(w, feats), final_t


def _weighted_sum(w: Tensor, feats: Tensor) -> Tensor:
    """``w @ feats`` in which a pair with weight 0 contributes nothing even when its features
    are NaN / Inf (the kernels only add composited pairs, so 0 * inf never happens there)."""
    bad = ~torch.isfinite(feats).all(1)
    if not bad.any():
        return w @ feats
    good = ~bad
    out = w[:, good] @ feats[good]
    wb = w[:, bad]
    # (P, k, C) for the k Gaussians with non-finite features only: IEEE w f where w != 0.
    contrib = torch.where((wb != 0)[:, :, None], wb[:, :, None] * feats[bad][None],
                          torch.zeros((), dtype=w.dtype, device=w.device))
    return out + contrib.sum(1)


def check_values(means: Tensor, covs: Tensor, opacities: Tensor, batch_ids: Tensor,
                 batch_size: int) -> None:
    """The op's value contract (docs/ops.md, "Input contract"), with the kernels' messages:
    the first Gaussian (lowest index; then batch id, means, covs, opacity) that breaks it is a
    ValueError naming the tensor, the index and the value."""
    checks = (
        ('batch_ids', (batch_ids < 0) | (batch_ids >= batch_size),
         lambda i: f'batch_ids must lie in [0, batch_size = {batch_size}), '
                   f'got batch_ids[{i}] = {batch_ids[i].item()}'),
        ('means', ~torch.isfinite(means).all(1),
         lambda i: f'means must be finite, got means[{i}] = {_row(means[i])}'),
        ('covs', ~torch.isfinite(covs).all(1),
         lambda i: f'covs must be finite, got covs[{i}] = {_row(covs[i])}'),
        ('opacities', ~((opacities >= 0) & (opacities <= 1)),
         lambda i: f'opacities must lie in [0, 1], got opacities[{i}] = '
                   f'{_row(opacities[i])}'),
    )
    first = [(int(bad.nonzero()[0]), k) for k, (_, bad, _) in enumerate(checks) if bad.any()]
    if first:
        i, k = min(first)
        raise ValueError(f'rasterize_bev_gaussians_reference: {checks[k][2](i)}')


def _row(t: Tensor) -> str:
    values = [f'{v:.9g}' for v in t.reshape(-1).tolist()]
    return values[0] if t.dim() == 0 else '(' + ', '.join(values) + ')'


def reference_forward(means: Tensor, covs: Tensor, features: Tensor, opacities: Tensor,
                      batch_ids: Tensor, batch_size: int, height: int, width: int,
                      blend: str = 'alpha', tile: int = 32) -> tuple[Tensor, Tensor]:
    """Reference forward returning the image and the final transmittance.

    Same arguments as :func:`rasterize_bev_gaussians_reference`; ``tile`` is the pixel chunk
    edge. Returns ``out`` (B, C, H, W) and ``final_T`` (B, H, W) (ones for ``"sum"``).
    """
    if blend not in ('alpha', 'sum'):
        raise ValueError(f'blend must be "alpha" or "sum", got {blend!r}')
    dtype, device = features.dtype, features.device
    n, channels = features.shape
    out_flat = features.new_zeros(batch_size * height * width, channels)
    final_t = torch.ones(batch_size * height * width, dtype=dtype, device=device)
    if n == 0:
        return (out_flat.view(batch_size, height, width, channels).permute(0, 3, 1, 2)
                .contiguous(), final_t.view(batch_size, height, width))

    check_values(means, covs, opacities, batch_ids, batch_size)
    sxx, sxy, syy = covs[:, 0], covs[:, 1], covs[:, 2]
    with torch.no_grad():
        det_nograd = sxx * syy - sxy * sxy
        # Positive definite in the input dtype: det > 0 and finite, conic finite.
        valid = (sxx > 0) & (syy > 0) & (det_nograd > 0) & torch.isfinite(det_nograd)
        for entry in (syy, -sxy, sxx):
            valid &= torch.isfinite(entry / det_nograd)
        lam = 0.5 * (sxx + syy) + torch.sqrt(0.25 * ((sxx - syy) * (sxx - syy)) + sxy * sxy)
        radius = torch.ceil(FOOTPRINT_SIGMAS * torch.sqrt(lam))
    # Gaussians that are not positive definite are replaced by harmless values through
    # torch.where, so they get an exactly zero gradient and never produce NaNs in the backward.
    one = torch.ones((), dtype=dtype, device=device)
    zero = torch.zeros((), dtype=dtype, device=device)
    vx = valid[:, None]
    mu = torch.where(vx, means, zero)
    c_xx = torch.where(valid, sxx, one)
    c_xy = torch.where(valid, sxy, zero)
    c_yy = torch.where(valid, syy, one)
    det = c_xx * c_yy - c_xy * c_xy
    conic = torch.stack([c_yy / det, -c_xy / det, c_xx / det], dim=1)
    opac = torch.where(valid, opacities, zero)

    need_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (means, covs, features, opacities))
    pix_y = torch.arange(height, dtype=dtype, device=device) + 0.5
    pix_x = torch.arange(width, dtype=dtype, device=device) + 0.5
    chunks, chunk_index = [], []
    for b in range(batch_size):
        with torch.no_grad():
            idx = torch.nonzero(valid & (batch_ids == b)).flatten()
            if blend == 'alpha':
                # Descending opacity, ties by lower index first (stable sort).
                order = torch.sort(-opacities[idx], stable=True).indices
                idx = idx[order]
        if idx.numel() == 0:
            continue
        mu_b, r_b = mu[idx], radius[idx]
        with torch.no_grad():
            lo_x, hi_x = mu_b[:, 0] - r_b, mu_b[:, 0] + r_b
            lo_y, hi_y = mu_b[:, 1] - r_b, mu_b[:, 1] + r_b
        for y0 in range(0, height, tile):
            y1 = min(y0 + tile, height)
            for x0 in range(0, width, tile):
                x1 = min(x0 + tile, width)
                with torch.no_grad():
                    # Conservative overlap of the footprint box with the chunk's centres; the
                    # exact footprint test happens per pixel inside _chunk.
                    hit = ((hi_x >= pix_x[x0]) & (lo_x <= pix_x[x1 - 1])
                           & (hi_y >= pix_y[y0]) & (lo_y <= pix_y[y1 - 1]))
                    sel = torch.nonzero(hit).flatten()
                if sel.numel() == 0:
                    continue
                gi = idx[sel]
                py, px = torch.meshgrid(pix_y[y0:y1], pix_x[x0:x1], indexing='ij')
                px, py = px.reshape(-1), py.reshape(-1)
                args = (px, py, mu[gi], conic[gi], opac[gi], features[gi], radius[gi],
                        blend == 'alpha')
                if need_grad:
                    res, ft = checkpoint(_chunk, *args, use_reentrant=False)
                else:
                    res, ft = _chunk(*args)
                rows = torch.arange(y0, y1, device=device)[:, None]
                cols = torch.arange(x0, x1, device=device)[None, :]
                flat = (b * height * width + rows * width + cols).reshape(-1)
                chunks.append(res)
                chunk_index.append(flat)
                final_t[flat] = ft.detach()
    if chunks:
        out_flat = out_flat.index_add(0, torch.cat(chunk_index), torch.cat(chunks))
    out = out_flat.view(batch_size, height, width, channels).permute(0, 3, 1, 2).contiguous()
    return out, final_t.view(batch_size, height, width)


def rasterize_bev_gaussians_reference(means: Tensor, covs: Tensor, features: Tensor,
                                      opacities: Tensor, batch_ids: Tensor, batch_size: int,
                                      height: int, width: int, blend: str = 'alpha') -> Tensor:
    """PyTorch twin of :func:`gaussianlss_ops.rasterize_bev_gaussians` (same arguments and
    result).

    Args:
        means: (N, 2) BEV pixel coordinates (x = column, y = row), pixels.
        covs: (N, 3) covariance (s_xx, s_xy, s_yy), pixel^2.
        features: (N, C) features.
        opacities: (N,) opacities in [0, 1].
        batch_ids: (N,) int64 sample index in [0, batch_size).
        batch_size, height, width: output size.
        blend: ``"alpha"`` (front-to-back by descending opacity) or ``"sum"``.

    Returns:
        (batch_size, C, height, width) tensor of the features' dtype, differentiable with
        respect to means, covs, features and opacities.
    """
    return reference_forward(means, covs, features, opacities, batch_ids, batch_size, height,
                             width, blend)[0]
