"""Helpers of the deployment tests: skips with a reason, Gaussian sets, one-node exports."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch

NAMES = ['means', 'covs', 'features', 'opacities', 'batch_ids', 'batch_ref']


def need_onnx() -> None:
    for mod in ('onnx', 'onnxruntime'):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f'{mod} is not installed (requirements/stack.lock.txt pins it; '
                        'tools/bootstrap.sh installs it)')


def need_custom_ops() -> None:
    need_onnx()
    from gaussianlss_ops import has_ops
    from gaussianlss_ops.onnx import has_custom_ops_library
    if not has_ops():
        pytest.skip('the op library ops/_C*.so is not built')
    if not has_custom_ops_library():
        pytest.skip('the ONNX Runtime custom-op library gaussianlss_ops/_onnxruntime*.so is '
                    'not built (python tools/deployment/fetch_onnxruntime_headers.py, then '
                    'python setup.py build_ext --inplace; tools/bootstrap.sh does both)')


class Splat(torch.nn.Module):
    """The op on plain inputs; the batch size is the length of ``batch_ref`` (a traced,
    dynamic shape, as in the view transformer)."""

    def __init__(self, height: int, width: int, blend: str) -> None:
        super().__init__()
        self.height, self.width, self.blend = height, width, blend

    def forward(self, means, covs, features, opacities, batch_ids, batch_ref):
        from gaussianlss_ops import rasterize_bev_gaussians
        return rasterize_bev_gaussians(means, covs, features, opacities, batch_ids,
                                       batch_ref.shape[0], self.height, self.width, self.blend)


def export_splat(path: Path, height: int, width: int, blend: str, channels: int = 4) -> Path:
    """A one-node ONNX file of the op (dynamic N and batch)."""
    n = 6
    args = (torch.rand(n, 2) * 4, torch.tensor([[2.0, 0.3, 1.5]]).repeat(n, 1),
            torch.rand(n, channels), torch.rand(n), torch.zeros(n, dtype=torch.long),
            torch.zeros(2))
    dyn = {k: {0: 'num_gaussians'} for k in NAMES[:5]}
    dyn['batch_ref'] = {0: 'batch'}
    dyn['out'] = {0: 'batch'}
    torch.onnx.export(Splat(height, width, blend), args, str(path), opset_version=17,
                      input_names=NAMES, output_names=['out'], dynamic_axes=dyn)
    return path


def gaussians(n: int, batch: int, spread: float, channels: int = 4, grid=(20, 24),
              seed: int = 0) -> tuple[torch.Tensor, ...]:
    """``n`` random Gaussians (orientations, anisotropy, opacities, samples) around and
    partly outside a ``grid`` (H, W); ``spread`` (px^2) scales the larger variance (wide:
    footprints over the whole grid), plus the ``batch_ref`` of length ``batch``."""
    g = torch.Generator().manual_seed(seed)
    h, w = grid
    means = torch.rand(n, 2, generator=g) * torch.tensor([w + 8.0, h + 8.0]) - 4.0
    big = torch.rand(n, generator=g) * spread + 0.1
    small = torch.rand(n, generator=g) * 2.0 + 0.1
    th = torch.rand(n, generator=g) * 3.1416
    cs, sn = th.cos(), th.sin()
    covs = torch.stack([big * cs * cs + small * sn * sn, (big - small) * cs * sn,
                        big * sn * sn + small * cs * cs], 1)
    feats = torch.randn(n, channels, generator=g)
    opac = torch.rand(n, generator=g)
    bids = torch.randint(0, batch, (n,), generator=g)
    return means, covs, feats, opac, bids, torch.zeros(batch)


def feed(args) -> dict:
    return {k: v.numpy() for k, v in zip(NAMES, args)}


def check_pinned_fetch(tmp_path: Path, archive: bytes, suffix: str, prefix: str,
                       names: tuple[str, str], good: bytes, bad: bytes, fetch, present) -> dict:
    """A header fetch (``fetch(dest, pins)``, ``present(dest, pins)``) on a local archive
    whose ``prefix + names[1]`` holds ``bad``: refused while its pin is ``good``'s sum,
    taken once the pin is ``bad``'s. Returns the pins."""
    import hashlib

    (tmp_path / f'a{suffix}').write_bytes(archive)
    pins = dict(url=(tmp_path / f'a{suffix}').as_uri(), prefix=prefix,
                env='GLSS_TEST_NO_SUCH_VAR', cache_subdir='x',
                files={n: hashlib.sha256(good).hexdigest() for n in names})
    dest = tmp_path / 'include'
    with pytest.raises(RuntimeError, match=f'{names[1]} .* refusing it'):
        fetch(dest, pins)
    assert not present(dest, pins)
    pins['files'][names[1]] = hashlib.sha256(bad).hexdigest()
    fetch(dest, pins)
    assert present(dest, pins)
    assert (dest / names[0]).read_bytes() == good and (dest / names[1]).read_bytes() == bad
    return pins
