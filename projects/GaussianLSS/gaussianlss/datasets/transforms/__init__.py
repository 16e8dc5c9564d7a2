"""Pipeline transforms of the GaussianLSS data layer, one module per stage.

Order in a pipeline: loading -> image augmentation (-> photometric distortion) -> BEV
augmentation -> BEV targets / map layers / LiDAR depth -> (optional box filters) -> packing. All are
registered in mmdet3d's ``TRANSFORMS``.
"""
from .bev_aug import GaussianLSSBEVAug
from .bev_targets import GaussianLSSBEVTargets
from .formatting import PackGaussianLSSInputs
from .image_aug import GaussianLSSImageAug
from .lidar_depth import GaussianLSSLidarDepth
from .loading import LoadGaussianLSSAnnotations3D, LoadGaussianLSSMultiViewImages
from .map_layers import GaussianLSSMapLayers
from .photometric import GaussianLSSMultiViewPhotoMetric

__all__ = [
    'LoadGaussianLSSMultiViewImages', 'LoadGaussianLSSAnnotations3D', 'GaussianLSSImageAug',
    'GaussianLSSBEVAug', 'GaussianLSSBEVTargets', 'GaussianLSSMapLayers',
    'PackGaussianLSSInputs', 'GaussianLSSMultiViewPhotoMetric', 'GaussianLSSLidarDepth',
]
