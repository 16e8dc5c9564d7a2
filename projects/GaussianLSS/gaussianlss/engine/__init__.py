"""Training-loop pieces (mmengine hooks) of the plugin."""
from .retained_gaussians_hook import (GaussianLSSRetainedGaussiansHook,  # noqa: F401
                                      find_view_transform)

__all__ = ['GaussianLSSRetainedGaussiansHook', 'find_view_transform']
