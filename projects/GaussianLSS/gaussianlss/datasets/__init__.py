"""nuScenes data layer: info conversion, the dataset class and the pipeline transforms.

Importing this package registers ``GaussianLSSNuScenesDataset`` and the class-balancing
wrapper ``GaussianLSSCBGSDataset`` (``DATASETS``), the
per-sample-seeded ``GaussianLSSSeededSampler`` (``DATA_SAMPLERS``) and the transforms of
:mod:`.transforms` (``TRANSFORMS``) in mmdet3d's registries.
"""
from .class_balanced import GaussianLSSCBGSDataset
from .nuscenes_dataset import GaussianLSSNuScenesDataset
from .seeded_samples import GaussianLSSSeededSampler, SeededSamplesMixin
from .transforms import (GaussianLSSBEVAug, GaussianLSSBEVTargets, GaussianLSSImageAug,
                         GaussianLSSMapLayers, LoadGaussianLSSAnnotations3D,
                         LoadGaussianLSSMultiViewImages, PackGaussianLSSInputs)

__all__ = [
    'GaussianLSSNuScenesDataset', 'GaussianLSSCBGSDataset', 'LoadGaussianLSSMultiViewImages',
    'LoadGaussianLSSAnnotations3D', 'GaussianLSSImageAug', 'GaussianLSSBEVAug',
    'GaussianLSSBEVTargets', 'GaussianLSSMapLayers', 'PackGaussianLSSInputs',
    'GaussianLSSSeededSampler', 'SeededSamplesMixin',
]
