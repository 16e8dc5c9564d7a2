"""BEV decoders (registered in mmdet3d's ``MODELS``)."""
from .unet_decoder import GaussianLSSUNetDecoder

__all__ = ['GaussianLSSUNetDecoder']
