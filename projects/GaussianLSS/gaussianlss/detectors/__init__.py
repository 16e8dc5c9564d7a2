"""Camera-only 3D detectors that wire a view transformer into a detection head.

``GaussianLSSBEVFusionCamera`` subclasses mmdetection3d's ``projects/BEVFusion`` detector, which
is not part of the mmdet3d package: it is registered only when ``projects.BEVFusion.bevfusion``
imports (upstream's ``projects/`` on ``PYTHONPATH``, BEVFusion's ops built). Otherwise the name
resolves to a builder that retries that import and raises its error, so the plugin always
imports and a config naming the type says what is missing.
"""
import importlib

from mmdet3d.registry import MODELS

from .bev_detector import GaussianLSSBEVDet, boxes_to_original_frame, check_head_grid
from .query_detector import GaussianLSSBEVFormerDet

__all__ = ['GaussianLSSBEVDet', 'GaussianLSSBEVFormerDet', 'boxes_to_original_frame',
           'check_head_grid']

_UPSTREAM = 'projects.BEVFusion.bevfusion'
try:
    importlib.import_module(_UPSTREAM)
except ImportError as _err:
    BEVFUSION_IMPORT_ERROR: ImportError | None = _err

    # A builder, not the class: it exists so that a config naming the type gets the reason
    # instead of "not in the registry". It retries, so projects/ added to the path after the
    # plugin was imported still works (the real class then replaces this entry).
    @MODELS.register_module(name='GaussianLSSBEVFusionCamera')
    def _bevfusion_camera_unavailable(**cfg):
        try:
            importlib.import_module(_UPSTREAM)
        except ImportError as err:
            raise ImportError(
                "GaussianLSSBEVFusionCamera subclasses mmdetection3d's projects/BEVFusion "
                f'BEVFusion, which does not import: {err!r}. Put a clone of mmdetection3d '
                "v1.4.0 on PYTHONPATH (its root, so that 'projects.BEVFusion' imports) and "
                'build its ops (python projects/BEVFusion/setup.py develop, needs CUDA); see '
                'configs/bevfusion/gaussianlss_bevfusion_camera_nus.py') from err
        from . import bevfusion_camera
        return bevfusion_camera.GaussianLSSBEVFusionCamera(**cfg)
else:
    BEVFUSION_IMPORT_ERROR = None
    from .bevfusion_camera import GaussianLSSBEVFusionCamera  # noqa: F401
    __all__.append('GaussianLSSBEVFusionCamera')
