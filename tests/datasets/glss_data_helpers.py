"""Helpers of the data-layer tests: a synthetic camera, blob images, a tiny map file."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CAMS = ('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT',
        'CAM_BACK_RIGHT')


def front_camera(width: int = 800, height: int = 450) -> tuple[np.ndarray, np.ndarray]:
    """A pinhole camera 1.5 m up, looking along LiDAR +y: (cam2img 3x3, lidar2cam 4x4)."""
    k = np.array([[500.0, 0.0, width / 2 + 3.3], [0.0, 500.0, height / 2 - 7.1], [0, 0, 1.0]])
    # camera axes in LiDAR coordinates: x_cam = x, y_cam = -z (down), z_cam = y (forward)
    r = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    lidar2cam = np.eye(4)
    lidar2cam[:3, :3] = r
    lidar2cam[:3, 3] = -r @ np.array([0.2, 0.5, 1.5])
    return k, lidar2cam


def blob_image(height: int, width: int, centre: tuple[float, float],
               sigma: float = 4.0) -> np.ndarray:
    """(H, W, 3) uint8 image, black with a Gaussian blob at continuous pixel ``centre``."""
    jj, ii = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    g = np.exp(-((jj - centre[0]) ** 2 + (ii - centre[1]) ** 2) / (2 * sigma ** 2))
    img = np.round(255 * g).astype(np.uint8)
    return np.repeat(img[..., None], 3, axis=2)


def blob_centroid(img: np.ndarray) -> tuple[float, float]:
    """Intensity centroid (u, v) of a blob image in continuous pixel coordinates."""
    w = img[..., 0].astype(np.float64)
    w = np.where(w > 20, w, 0.0)
    jj, ii = np.meshgrid(np.arange(img.shape[1]) + 0.5, np.arange(img.shape[0]) + 0.5)
    return float((w * jj).sum() / w.sum()), float((w * ii).sum() / w.sum())


def write_map(root: Path, location: str = 'singapore-onenorth', polygons=(), lines=(),
              layer_of_polygon=None, layer_of_line=None) -> Path:
    """Write a minimal map-expansion v1.3 JSON that ``NuScenesMap`` loads.

    Args:
        polygons: list of (exterior (K, 2), [holes]) in global metres.
        lines: list of (K, 2) polylines in global metres.
        layer_of_polygon: layer name per polygon ('drivable_area', 'ped_crossing', 'walkway').
        layer_of_line: layer name per line ('road_divider', 'lane_divider').
    """
    layers = {k: [] for k in ('drivable_area', 'road_segment', 'road_block', 'lane',
                              'ped_crossing', 'walkway', 'stop_line', 'carpark_area',
                              'road_divider', 'lane_divider', 'traffic_light', 'lane_connector')}
    nodes, polys, lns = [], [], []

    def add_nodes(pts):
        toks = []
        for x, y in pts:
            tok = f'n{len(nodes)}'
            nodes.append(dict(token=tok, x=float(x), y=float(y)))
            toks.append(tok)
        return toks

    for i, (ext, holes) in enumerate(polygons):
        ptok = f'p{i}'
        polys.append(dict(token=ptok, exterior_node_tokens=add_nodes(ext),
                          holes=[dict(node_tokens=add_nodes(h)) for h in holes]))
        layer = layer_of_polygon[i] if layer_of_polygon else 'drivable_area'
        if layer == 'drivable_area':
            layers[layer].append(dict(token=f'da{i}', polygon_tokens=[ptok]))
        else:
            layers[layer].append(dict(token=f'{layer}{i}', polygon_token=ptok))
    for i, pts in enumerate(lines):
        ltok = f'l{i}'
        lns.append(dict(token=ltok, node_tokens=add_nodes(pts)))
        layer = layer_of_line[i] if layer_of_line else 'lane_divider'
        layers[layer].append(dict(token=f'{layer}{i}', line_token=ltok))
    obj = dict(version='1.3', canvas_edge=[3000.0, 3000.0], polygon=polys, line=lns, node=nodes,
               arcline_path_3={}, connectivity={}, **layers)
    path = root / 'maps' / 'expansion' / f'{location}.json'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))
    return path
