"""GaussianLSS for MMDetection3D: the plugin package.

Importing it registers every module of the plugin in mmdet3d's registries; configs do so
with ``custom_imports = dict(imports=['projects.GaussianLSS.gaussianlss'])``. It does not
need the compiled ``ops._C`` extension: the splatting op reports a missing build at its
first call.
"""
from . import datasets, necks  # noqa: F401

__version__ = '0.1.0'
