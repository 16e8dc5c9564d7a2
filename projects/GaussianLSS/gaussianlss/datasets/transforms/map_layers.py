"""Map-layer stage: rasterise the nuScenes map expansion onto the BEV grid.

For each sample the map records around the ego are taken from ``NuScenesMap`` (one per
``(data_root, location)``, cached per process together with the records' geometry as numpy
arrays), mapped from global to the augmented LiDAR frame and drawn with cv2 on the grid of
:class:`...geometry.BEVGrid`::

    X_bev = lidar_aug_matrix @ inv(ego2global @ lidar2ego) @ [x_g, y_g, z_ground, 1]

where ``z_ground`` is the z of the ego pose (nuScenes ego poses lie on the ground, z = 0), so a
map point is the ground point under it; its (x, y) in the augmented LiDAR frame gives the BEV
pixel. Below, ``p`` is a vertex in continuous BEV pixel units (pixel ``(r, c)`` has its centre
at ``(c + 0.5, r + 0.5)``) and ``p - 0.5`` the same vertex in OpenCV's convention (pixel
centres on integers).

Polygon layers (``fill_rule``), one polygon after the other in the map file's record order:

* ``'center_inside'`` (default): a pixel is set when its centre lies inside the polygon
  (:func:`...geometry.fill_polygons`, even-odd over the polygon's rings, so its holes are cut;
  a centre on a left/bottom edge is inside, on a right/top edge outside); polygons are OR-ed.
* ``'fillpoly'`` (the rule of the nuScenes devkit's ``NuScenesMap.get_map_mask``, which the
  authors' code calls): the vertices are rounded, ``a = round(p - 0.5)`` (numpy, half to
  even); ``cv2.fillPoly`` (``LINE_8``) sets the exterior's pixels to 1, boundary included,
  then the holes' pixels, their boundary included, to 0. A hole therefore also clears what
  earlier polygons set there (the devkit's drawing order).

Line layers (``line_vertices``), drawn with ``cv2.polylines(thickness=line_width, LINE_8)``:

* ``'subpixel'`` (default): vertices ``p - 0.5`` in 1/256 pixel fixed point;
* ``'floor'`` (the devkit's): vertices truncated to integers, ``floor(p - 0.5)``.

``line_width`` is cv2's thickness: a thickness-2 line covers the pixels within about one pixel
of its centre line, 3 pixels across for an axis-parallel line (the devkit draws thickness 2).

With ``skip_invalid_polygons`` the polygons that shapely reports invalid (self-intersecting
rings, ...) are left out of every polygon layer except ``drivable_area``, as the devkit does.
Unlike the devkit, the geometry is not clipped to the grid's patch before it is drawn, which
can change only pixels on the border of the grid (where a clipped vertex is rounded).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS

from ...geometry import BEVGrid, fill_polygons

__all__ = ['GaussianLSSMapLayers', 'MAP_POLYGON_LAYERS', 'MAP_LINE_LAYERS', 'map_file_path',
           'MAP_FILL_RULES', 'LINE_VERTEX_RULES']

MAP_POLYGON_LAYERS = ('drivable_area', 'road_segment', 'road_block', 'lane', 'ped_crossing',
                      'walkway', 'stop_line', 'carpark_area')
MAP_LINE_LAYERS = ('road_divider', 'lane_divider')
# Output layers made of several map-expansion layers.
COMPOSITE_LAYERS = {'divider': ('road_divider', 'lane_divider')}
# Polygon fill rules (the names of GaussianLSSBEVTargets' fill_rule) and line vertex rules.
MAP_FILL_RULES = ('center_inside', 'fillpoly')
LINE_VERTEX_RULES = ('subpixel', 'floor')
# The devkit checks polygon validity in every polygon layer but this one.
_NO_VALIDITY_CHECK = ('drivable_area',)

_SHIFT = 8
_DOWNLOAD_HINT = ('download the nuScenes map expansion (nuScenes-map-expansion-v1.3.zip) from '
                  'https://www.nuscenes.org/download and extract it into {root}/maps so that '
                  '{root}/maps/expansion/<location>.json exists')


def map_file_path(data_root: str | Path, location: str) -> Path:
    """Path of the map-expansion JSON of ``location`` under ``data_root``."""
    return Path(data_root) / 'maps' / 'expansion' / f'{location}.json'


class _MapGeometry:
    """All records of the needed layers of one map, as numpy arrays with bounding boxes."""

    def __init__(self, data_root: str, location: str, layers: Sequence[str]) -> None:
        from nuscenes.map_expansion.map_api import NuScenesMap

        path = map_file_path(data_root, location)
        if not path.is_file():
            raise FileNotFoundError(f'map expansion file not found: {path}; '
                                    + _DOWNLOAD_HINT.format(root=data_root))
        try:
            self.nusc_map = NuScenesMap(dataroot=str(data_root), map_name=location)
        except (ValueError, KeyError, TypeError) as err:
            # the devkit's json.load / record lookups fail without naming the file
            # (JSONDecodeError is a ValueError)
            raise ValueError(f'map expansion file {path} cannot be read ({type(err).__name__}: '
                             f'{err}): it is corrupt or truncated, or not a map-expansion '
                             'v1.3 file; ' + _DOWNLOAD_HINT.format(root=data_root)) from err
        # layer -> (list of geometries, (R, 4) bboxes x_min, y_min, x_max, y_max,
        #           (R,) bool shapely validity of each geometry)
        self.layers: dict[str, tuple[list, np.ndarray, np.ndarray]] = {}
        for layer in layers:
            self.layers[layer] = self._load_layer(layer)

    def _load_layer(self, layer: str) -> tuple[list, np.ndarray, np.ndarray]:
        nmap = self.nusc_map
        geoms, boxes, valid = [], [], []
        for rec in getattr(nmap, layer):
            if layer in MAP_LINE_LAYERS:
                line = nmap.extract_line(rec['line_token'])
                if line.is_empty:
                    continue
                geoms.append(np.asarray(line.coords, dtype=np.float64)[:, :2])
                boxes.append(line.bounds)
                valid.append(True)
            else:
                tokens = rec['polygon_tokens'] if 'polygon_tokens' in rec else [
                    rec['polygon_token']]
                for tok in tokens:
                    poly = nmap.extract_polygon(tok)
                    if poly.is_empty:
                        continue
                    rings = [np.asarray(poly.exterior.coords, dtype=np.float64)[:, :2]]
                    rings += [np.asarray(r.coords, dtype=np.float64)[:, :2]
                              for r in poly.interiors]
                    geoms.append(rings)
                    boxes.append(poly.bounds)
                    valid.append(bool(poly.is_valid))
        return (geoms, np.asarray(boxes, dtype=np.float64).reshape(-1, 4),
                np.asarray(valid, dtype=bool))


@TRANSFORMS.register_module()
class GaussianLSSMapLayers(BaseTransform):
    """Rasterise map-expansion layers on the BEV grid, following the BEV augmentation.

    Reads ``map_location`` (written per sample by
    ``tools/dataset_converters/create_data.py``), ``ego2global`` (4, 4),
    ``lidar_points['lidar2ego']`` (4, 4) and ``lidar_aug_matrix`` (4, 4, identity if absent).
    Writes ``gt_bev_map`` (L, H, W) uint8 {0, 1} and ``bev_map_layers`` (L names).

    Args:
        data_root: nuScenes root containing ``maps/expansion/<location>.json``.
        layers: output layers, each a map-expansion layer (``MAP_POLYGON_LAYERS``,
            ``MAP_LINE_LAYERS``) or ``'divider'`` (= road_divider + lane_divider).
        bev_range: ``(x_min, y_min, x_max, y_max)`` metres, as for the BEV targets.
        resolution: metres per pixel.
        line_width: cv2 thickness of the line layers, in BEV pixels (see the module docstring).
        fill_rule: polygon layers, ``'center_inside'`` (default) or ``'fillpoly'`` (the
            devkit's ``get_map_mask``, as the authors' code).
        line_vertices: line layers, ``'subpixel'`` (default) or ``'floor'`` (the devkit's).
        skip_invalid_polygons: leave out the invalid polygons of every polygon layer except
            ``drivable_area``, as the devkit (default False: draw them).
    """

    _cache: dict[tuple[str, str, tuple[str, ...]], _MapGeometry] = {}

    def __init__(self, data_root: str,
                 layers: Sequence[str] = ('drivable_area', 'ped_crossing', 'walkway',
                                          'divider'),
                 bev_range: Sequence[float] = (-50.0, -50.0, 50.0, 50.0),
                 resolution: float = 0.5, line_width: int = 2,
                 fill_rule: str = 'center_inside', line_vertices: str = 'subpixel',
                 skip_invalid_polygons: bool = False) -> None:
        self.data_root = str(data_root)
        self.layers = tuple(layers)
        if not self.layers:
            raise ValueError('layers must name at least one map layer')
        known = set(MAP_POLYGON_LAYERS) | set(MAP_LINE_LAYERS) | set(COMPOSITE_LAYERS)
        for layer in self.layers:
            if layer not in known:
                raise ValueError(f'unknown map layer {layer!r}; expected one of {sorted(known)}')
        self.grid = BEVGrid(tuple(bev_range), resolution)
        if int(line_width) < 1:
            raise ValueError(f'line_width must be >= 1 pixel, got {line_width}')
        self.line_width = int(line_width)
        for name, value, choices in (('fill_rule', fill_rule, MAP_FILL_RULES),
                                     ('line_vertices', line_vertices, LINE_VERTEX_RULES)):
            if value not in choices:
                raise ValueError(f'{name} must be one of {choices}, got {value!r}')
        self.fill_rule = fill_rule
        self.line_vertices = line_vertices
        self.skip_invalid_polygons = bool(skip_invalid_polygons)
        src = []
        for layer in self.layers:
            for s in COMPOSITE_LAYERS.get(layer, (layer,)):
                if s not in src:
                    src.append(s)
        self.source_layers = tuple(src)

    def _geometry(self, location: str) -> _MapGeometry:
        key = (self.data_root, location, self.source_layers)
        if key not in self._cache:
            self._cache[key] = _MapGeometry(self.data_root, location, self.source_layers)
        return self._cache[key]

    def transform(self, results: dict) -> dict:
        location = results.get('map_location')
        if not location:
            raise KeyError(f"results has no 'map_location' (sample {results.get('token', '?')}); "
                           'create the info files with '
                           '`python tools/dataset_converters/create_data.py nuscenes` '
                           '(it stores the log location per sample)')
        for key in ('ego2global', 'lidar_points'):
            if key not in results:
                raise KeyError(f'GaussianLSSMapLayers needs results[{key!r}]')
        if 'lidar2ego' not in results['lidar_points']:
            raise KeyError("GaussianLSSMapLayers needs results['lidar_points']['lidar2ego']")
        geo = self._geometry(str(location))
        ego2global = np.asarray(results['ego2global'], dtype=np.float64)
        lidar2global = ego2global @ np.asarray(results['lidar_points']['lidar2ego'],
                                               dtype=np.float64)
        aug = np.asarray(results.get('lidar_aug_matrix', np.eye(4)), dtype=np.float64)
        global2bev = aug @ np.linalg.inv(lidar2global)  # (4, 4)
        z_ground = float(ego2global[2, 3])
        patch = self._patch(np.linalg.inv(global2bev))

        def to_bev(xy: np.ndarray) -> np.ndarray:
            hom = np.concatenate([xy, np.full((len(xy), 1), z_ground), np.ones((len(xy), 1))],
                                 axis=1)
            return (hom @ global2bev.T)[:, :2]

        h, w = self.grid.shape
        rasters = {}
        for src in self.source_layers:
            geoms, bboxes, valid = geo.layers[src]
            canvas = np.zeros((h, w), np.uint8)
            if len(bboxes):
                keep = ((bboxes[:, 0] <= patch[2]) & (bboxes[:, 2] >= patch[0])
                        & (bboxes[:, 1] <= patch[3]) & (bboxes[:, 3] >= patch[1]))
                if self.skip_invalid_polygons and src not in MAP_LINE_LAYERS \
                        and src not in _NO_VALIDITY_CHECK:
                    keep &= valid
                hit = np.nonzero(keep)[0]  # record order: the drawing order
            else:
                hit = []
            for i in hit:
                if src in MAP_LINE_LAYERS:
                    self._draw_line(canvas, to_bev(geoms[i]))
                else:
                    self._fill_polygon(canvas, [to_bev(r) for r in geoms[i]])
            rasters[src] = canvas
        out = []
        for layer in self.layers:
            m = np.zeros((h, w), np.uint8)
            for src in COMPOSITE_LAYERS.get(layer, (layer,)):
                m |= rasters[src]
            out.append(m)
        results['gt_bev_map'] = np.stack(out)
        results['bev_map_layers'] = list(self.layers)
        results['bev_range'] = self.grid.bev_range
        results['bev_resolution'] = self.grid.resolution
        return results

    def _draw_line(self, canvas: np.ndarray, xy: np.ndarray) -> None:
        """Draw one polyline (K, 2) of BEV metres into ``canvas`` (``line_vertices``)."""
        if self.line_vertices == 'floor':
            pts = np.floor(self.grid.metric_to_cv2(xy)).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(canvas, [pts], isClosed=False, color=1, thickness=self.line_width,
                          lineType=cv2.LINE_8)
        else:
            pts = self.grid.metric_to_cv2(xy, shift=_SHIFT).reshape(-1, 1, 2)
            cv2.polylines(canvas, [pts], isClosed=False, color=1, thickness=self.line_width,
                          lineType=cv2.LINE_8, shift=_SHIFT)

    def _fill_polygon(self, canvas: np.ndarray, rings: list[np.ndarray]) -> None:
        """Draw one polygon (exterior, then holes; BEV metres) into ``canvas`` (``fill_rule``)."""
        h, w = canvas.shape
        if self.fill_rule == 'fillpoly':
            # the devkit's order: exterior to 1, boundary included, then its holes to 0
            pts = [np.round(self.grid.metric_to_cv2(r)).astype(np.int32).reshape(-1, 1, 2)
                   for r in rings]
            cv2.fillPoly(canvas, pts[:1], 1, lineType=cv2.LINE_8)
            if len(pts) > 1:
                cv2.fillPoly(canvas, pts[1:], 0, lineType=cv2.LINE_8)
        else:
            # Even-odd over one polygon's rings cuts its holes; polygons are filled one by one
            # so that overlapping polygons stay filled.
            px = [self.grid.metric_to_pixel(r) for r in rings]
            canvas |= fill_polygons((h, w), px).astype(np.uint8)

    def _patch(self, bev2global: np.ndarray) -> tuple[float, ...]:
        """Global axis-aligned box (x_min, y_min, x_max, y_max) covering the grid, +1 m."""
        x0, y0, x1, y1 = self.grid.bev_range
        # The ground lies at the LiDAR height below the sensor; take corners at several z so
        # that the tilt of the LiDAR frame cannot shrink the box.
        pts = np.array([[x, y, z, 1.0] for x in (x0, x1) for y in (y0, y1)
                        for z in (-5.0, 0.0, 5.0)])
        g = pts @ bev2global.T
        margin = 1.0
        return (g[:, 0].min() - margin, g[:, 1].min() - margin,
                g[:, 0].max() + margin, g[:, 1].max() + margin)

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(data_root={self.data_root!r}, layers={self.layers}, '
                f'bev_range={self.grid.bev_range}, resolution={self.grid.resolution}, '
                f'line_width={self.line_width}, fill_rule={self.fill_rule!r}, '
                f'line_vertices={self.line_vertices!r}, '
                f'skip_invalid_polygons={self.skip_invalid_polygons})')
