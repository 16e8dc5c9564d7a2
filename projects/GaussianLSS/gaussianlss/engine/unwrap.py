"""The bare model inside an mmengine/DDP wrapper: the one helper the hooks and the analysis code
(``projects.GaussianLSS.gaussianlss_tools``) unwrap a model with."""
from __future__ import annotations

from typing import Any

__all__ = ['unwrap_model']


def unwrap_model(model: Any) -> Any:
    """The bare model of a DDP/mmengine wrapper (``.module``), else the model itself."""
    from mmengine.model import is_model_wrapper

    return model.module if is_model_wrapper(model) else model
