"""GaussianLSS for MMDetection3D: the plugin package.

Importing it registers every module of the plugin in mmdet3d's registries; configs do so
with ``custom_imports = dict(imports=['projects.GaussianLSS.gaussianlss'])``. It does not
need the compiled extension of ``gaussianlss_ops`` (``ops/_C*.so``): the splatting op reports a
missing build at its first call.
"""
from . import (backbones, bev_decoders, data_preprocessors, datasets, detectors, engine,
               evaluation, geometry, heads, losses, necks, segmentors, task_modules,
               view_transforms)

__version__ = '0.1.0'

__all__ = [
    'backbones', 'bev_decoders', 'data_preprocessors', 'datasets', 'detectors', 'engine',
    'evaluation', 'geometry', 'heads', 'losses', 'necks', 'segmentors', 'task_modules',
    'view_transforms', '__version__',
]
