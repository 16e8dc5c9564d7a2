"""Pipeline transforms of the GaussianLSS data layer, one module per stage.

Order in a pipeline: loading -> image augmentation -> BEV augmentation -> BEV targets /
map layers -> (optional box filters) -> packing. All are registered in mmdet3d's
``TRANSFORMS``.
"""
from .bev_aug import GaussianLSSBEVAug
from .bev_targets import GaussianLSSBEVTargets
from .formatting import PackGaussianLSSInputs
from .image_aug import GaussianLSSImageAug
from .loading import LoadGaussianLSSAnnotations3D, LoadGaussianLSSMultiViewImages
from .map_layers import GaussianLSSMapLayers

__all__ = [
    'LoadGaussianLSSMultiViewImages', 'LoadGaussianLSSAnnotations3D', 'GaussianLSSImageAug',
    'GaussianLSSBEVAug', 'GaussianLSSBEVTargets', 'GaussianLSSMapLayers',
    'PackGaussianLSSInputs',
]
