"""Drawing code shared by tools/visualize.py, tools/browse_dataset.py, tools/quickstart.py and
the analysis plots. Registers nothing; imports OpenCV (and matplotlib only in :mod:`.plots`)."""
from .drawing import (bev_panel, denormalize_images, draw_bev_boxes, draw_projected_boxes,
                      gaussian_ellipse_panel, heat_panel, tile_images, tint_low_opacity, titled)
from .figures import (data_sample_figure, predict_for_visualization, prediction_figure,
                      result_figure, unwrap_model)

__all__ = [
    'bev_panel', 'denormalize_images', 'draw_bev_boxes', 'draw_projected_boxes',
    'gaussian_ellipse_panel', 'heat_panel', 'tile_images', 'tint_low_opacity', 'titled',
    'data_sample_figure', 'predict_for_visualization', 'prediction_figure', 'result_figure',
    'unwrap_model',
]
