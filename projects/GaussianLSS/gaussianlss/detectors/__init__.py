"""Camera-only 3D detectors that wire a view transformer into a detection head."""
from .bev_detector import GaussianLSSBEVDet  # noqa: F401
from .query_detector import GaussianLSSBEVFormerDet  # noqa: F401
