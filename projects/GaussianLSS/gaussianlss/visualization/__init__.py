"""Drawing code of the plugin: the panels (:mod:`.drawing`) and the picture of a test-loop
output that ``GaussianLSSShowResultsHook`` draws (:func:`result_figure`); the tools' pictures
of a prediction or a data sample build on the same panels
(``projects.GaussianLSS.gaussianlss_tools.figures``). Registers nothing; imports OpenCV."""
from .drawing import (bev_panel, denormalize_images, draw_bev_boxes, draw_projected_boxes,
                      gaussian_ellipse_panel, heat_panel, tile_images, tint_low_opacity, titled)
from .figures import result_figure

__all__ = [
    'bev_panel', 'denormalize_images', 'draw_bev_boxes', 'draw_projected_boxes',
    'gaussian_ellipse_panel', 'heat_panel', 'tile_images', 'tint_low_opacity', 'titled',
    'result_figure',
]
