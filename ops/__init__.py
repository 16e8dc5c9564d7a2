"""Gaussian BEV splatting op of GaussianLSS, installed as the package ``gaussianlss_ops``.

The sources live in the repository's ``ops/`` folder (setup.py's ``package_dir``; in a source
checkout the root's ``gaussianlss_ops.py`` maps the name onto the folder).
``from gaussianlss_ops import rasterize_bev_gaussians`` works without the compiled extension
(``ops/_C*.so``); the first call then raises an error that names the build command (see
:mod:`gaussianlss_ops._extension`). :func:`rasterize_bev_gaussians_reference` is the
pure-PyTorch twin. ``gaussianlss_ops.onnx``: the ONNX export of the op and its ONNX Runtime
custom op (docs/deployment.md); imported on demand.
"""
from ._extension import has_cuda_kernels, has_ops
from .rasterize import rasterize_bev_gaussians, rasterize_bev_gaussians_with_state
from .reference import rasterize_bev_gaussians_reference

__all__ = [
    'rasterize_bev_gaussians', 'rasterize_bev_gaussians_with_state',
    'rasterize_bev_gaussians_reference', 'has_ops', 'has_cuda_kernels'
]
