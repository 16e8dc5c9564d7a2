"""Lazy loading of the compiled ``gaussianlss_ops._C`` library (``ops/_C*.so``: schema,
CPU/CUDA kernels, autograd).

Importing :mod:`gaussianlss_ops` never loads or builds anything, so configs that merely import
the plugin work on machines without the compiled library. The library is loaded on the first
call of an op; when it is missing or broken, that call raises :class:`RuntimeError` naming the
build command and carrying the original load error.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import os.path as osp
import threading

import torch

__all__ = ['BUILD_HINT', 'ensure_loaded', 'has_ops', 'has_cuda_kernels', 'library_path']

_OPS = ('rasterize_bev_gaussians_forward', 'rasterize_bev_gaussians_backward')
BUILD_HINT = ('build it from the repository root with `pip install --no-build-isolation -e .` '
              '(or `python setup.py build_ext --inplace`; `FORCE_CUDA=0` for a CPU-only build)')

_lock = threading.Lock()
_loaded = False
_error: BaseException | None = None


def library_path() -> str | None:
    """Path of the compiled ``ops/_C*.so`` next to this file, or None when it is not built."""
    here = osp.dirname(osp.abspath(__file__))
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        candidate = osp.join(here, '_C' + suffix)
        if osp.isfile(candidate):
            return candidate
    spec = importlib.util.find_spec(f'{__package__}._C')
    return spec.origin if spec is not None and spec.origin else None


def _registered() -> bool:
    names = torch._C._dispatch_get_all_op_names()
    return all(f'gaussian_lss::{op}' in names for op in _OPS)


def _load() -> None:
    global _loaded, _error
    with _lock:
        if _loaded or _error is not None:
            return
        try:
            if not _registered():
                path = library_path()
                if path is None:
                    raise ImportError(f'no compiled library ops/_C*.so next to {__file__}')
                # A plain shared library (TORCH_LIBRARY registrations, no Python module init).
                torch.ops.load_library(path)
            if not _registered():
                raise ImportError('the library loaded but registered no gaussian_lss ops')
            # The forward's fake-tensor implementation (a data-dependent output length).
            from ._meta import register_abstract_forward
            register_abstract_forward()
            _loaded = True
        except (ImportError, OSError, RuntimeError) as exc:
            _error = exc


def has_ops() -> bool:
    """Whether the compiled ops can be loaded (tries once; never raises)."""
    _load()
    return _loaded


def ensure_loaded() -> None:
    """Loads ``gaussianlss_ops._C`` or raises RuntimeError naming the build command and cause."""
    if _loaded:  # lock-free once loaded, so torch.compile traces through the wrapper
        return
    _load()
    if not _loaded:
        raise RuntimeError(
            f'gaussianlss_ops.rasterize_bev_gaussians needs the compiled extension ops/_C*.so, '
            f'which could not be loaded ({type(_error).__name__}: {_error}); {BUILD_HINT}'
        ) from _error


def has_cuda_kernels() -> bool:
    """Whether the loaded library has CUDA kernels for the op (False when not built/loaded)."""
    if not has_ops():
        return False
    return bool(torch._C._dispatch_has_kernel_for_dispatch_key(
        f'gaussian_lss::{_OPS[0]}', 'CUDA'))
