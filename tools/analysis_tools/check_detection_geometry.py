"""Check a detection pipeline's boxes against the rendered objects, after every augmentation.

Usage::

    python tools/analysis_tools/check_detection_geometry.py [CONFIG ...] --data-root ROOT
        [--samples N] [--draws K] [--out FILE.json]

ROOT is a synthetic nuScenes set written with ``--write-debug``
(``tools/dataset_converters/create_synthetic_nuscenes.py --write-debug``): next to every camera
image it keeps the renderer's per-pixel object ids and ray distances, i.e. where each annotated
object was drawn.
Those pixels are the ground truth that nothing in the pipeline computed.

For each case (a fixed augmentation: each BEV flip, rotation, scale, translation, each image
flip, rotation and resize/crop, and combinations; then ``--draws`` random draws of every
CONFIG's own training pipeline) the sample goes through the loading stages (the original) and
through the whole pipeline up to packing (the augmented), and for every annotated object that
survives the filters:

* **pixels follow the matrix** (``colour_r``): every object pixel ``p`` of the original image is
  mapped by the packed ``img_aug_matrix`` to ``p'``; the Pearson correlation of the original
  colours at ``p`` and the packed image's colours at ``p'``. A warp that disagrees with its
  matrix decorrelates them (``colour_r_shuffled``: the same with ``p'`` shuffled).
* **lifting lands in the box** (``inside``): ``p'`` with its camera depth is unprojected by the
  view transformers' own chain (``geometry.unproject_pixels`` on the packed metainfo:
  ``lidar2img``, ``img_aug_matrix``, ``lidar_aug_matrix``); the fraction of these points that
  fall inside the packed (augmented) box.
* **orientation** (``yaw_err``): the object's surface points in the augmented box's own frame
  against the same points in the original box's frame (mirrored when the augmentation is a
  reflection); the angle of the best 2D rotation between the two (Procrustes), in radians.
  0 when the augmented box turned with the object; pi when its heading points backwards.
* **front/back of the rendering** (``front_ok``): for cars, trucks and construction vehicles
  the top of the rendered shape (cabin, cargo, cab windows) reaches the back of the box but
  not its front; the fraction of such objects (seen by at least 30 pixels) that show more top
  points far behind the centre than far ahead of it, in the original box frame. This checks
  the annotation's heading against what was drawn.
* **velocity** (``vel_ok``): the fraction of moving objects (> 0.5 m/s) whose velocity keeps
  its sign along the heading (forward stays forward).
* **test-time inverse** (``inverse_err``): ``boxes_to_original_frame`` of the augmented boxes
  against the original boxes (max abs over centre, size, wrapped yaw, velocity).

Each case's row gives the worst object (min fraction, max error). A correct pipeline has
``inside`` near 1 (the edge pixels of an object may round off it), ``yaw_err`` near 0,
``front_ok`` 1, ``vel_ok`` 1, ``inverse_err`` near 0 and ``colour_r`` well above
``colour_r_shuffled``.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from projects.GaussianLSS.gaussianlss_tools import tool_utils

LOADERS = ('LoadGaussianLSSMultiViewImages', 'LoadGaussianLSSAnnotations3D')
# categories whose rendered top (above 0.85 h) spans x in [-l/2, hi l] of the box frame, hi < 0.5
# (traffic.py's shapes: a car's cabin, a truck's cargo, a construction vehicle's cab)
TOP_FRONT_EDGE = {'vehicle.car': 0.18, 'vehicle.truck': 0.27, 'vehicle.construction': 0.05}
MIN_PIXELS = 30


def fixed_cases(image_size: Sequence[int] = (256, 704)) -> dict[str, list[dict]]:
    """The fixed augmentations: name -> [image aug config, BEV aug config]."""
    h, w = image_size
    img_test = dict(type='GaussianLSSImageAug', final_size=(h, w), resize_lim=None,
                    test_mode=True)

    def img(**kw):
        return dict(dict(type='GaussianLSSImageAug', final_size=(h, w), resize_lim=(0.44, 0.44),
                         bot_pct_lim=(0.0, 0.0)), **kw)

    def bev(rot=0.0, scale=1.0, fx=0.0, fy=0.0, trans=(0.0, 0.0, 0.0)):
        return dict(type='GaussianLSSBEVAug', rot_range=(rot, rot),
                    scale_ratio_range=(scale, scale), flip_x_prob=fx, flip_y_prob=fy,
                    translation_std=trans)

    return {
        'identity': [img_test, bev()],
        'bev flip x': [img_test, bev(fx=1.0)],
        'bev flip y': [img_test, bev(fy=1.0)],
        'bev flip x+y': [img_test, bev(fx=1.0, fy=1.0)],
        'bev rot +22.5 deg': [img_test, bev(rot=0.3927)],
        'bev rot -22.5 deg': [img_test, bev(rot=-0.3927)],
        'bev scale 0.95': [img_test, bev(scale=0.95)],
        'bev scale 1.05': [img_test, bev(scale=1.05)],
        'bev translation': [img_test, dict(bev(), translation_range=(20.0, 30.0, 0.0),
                                           translation_std=(0.0, 0.0, 0.0))],
        'bev rot+scale+flip x+y': [img_test, bev(rot=0.3, scale=1.05, fx=1.0, fy=1.0)],
        'image flip': [img(rand_flip=True, flip_prob=1.0), bev()],
        'image rot +5.4 deg': [img(rot_lim=(5.4, 5.4)), bev()],
        'image resize 0.38 crop': [img(resize_lim=(0.38, 0.38)), bev()],
        'image resize 0.55 crop': [img(resize_lim=(0.55, 0.55)), bev()],
        'image flip + bev flip x': [img(rand_flip=True, flip_prob=1.0), bev(fx=1.0)],
        'image flip+rot + bev rot+flip y': [img(rand_flip=True, flip_prob=1.0,
                                                rot_lim=(-5.4, -5.4)), bev(rot=-0.2, fy=1.0)],
    }


def _debug_maps(data_root: Path, results: dict) -> list[dict] | None:
    """Per view: the renderer's ``ids`` (H, W) and ``depth`` (ray distance), or None when the
    set was written without ``--write-debug``."""
    out = []
    for cam in results['cam_names']:
        token = results['images'][cam].get('sample_data_token')
        path = data_root / 'debug' / f'{token}.npz'
        if token is None or not path.is_file():
            return None
        z = np.load(path)
        out.append(dict(ids=z['ids'].astype(np.int64), depth=z['depth'].astype(np.float64)))
    return out


def _box_local(points: np.ndarray, box: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(P, 3) points in a LiDAR box's frame (bottom-centre origin, x along the heading), divided
    by ``scale``."""
    c, s = np.cos(box[6]), np.sin(box[6])
    d = points - box[None, :3]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1) / scale


def _inside(local: np.ndarray, box: np.ndarray, margin: float) -> np.ndarray:
    return ((np.abs(local[:, 0]) <= box[3] / 2 + margin)
            & (np.abs(local[:, 1]) <= box[4] / 2 + margin)
            & (local[:, 2] >= -margin) & (local[:, 2] <= box[5] + margin))


def object_pixels(maps: list[dict], results: dict, stride: int = 2) -> list[dict]:
    """Object pixels of the original views and their points in the original LiDAR frame.

    Returns one dict per (view, object id) with ``view``, ``id``, ``uv`` (P, 2) continuous
    pixel centres, ``zdepth`` (P,) camera z-depths and ``points`` (P, 3); object edges are
    left out (a pixel counts when its 3x3 neighbourhood has the same id).
    """
    out = []
    for v, m in enumerate(maps):
        ids, ray = m['ids'], m['depth']
        k = results['cam2img'][v][:3, :3]
        cam2lidar = results['cam2lidar'][v]
        same = np.ones_like(ids, bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                same &= np.roll(np.roll(ids, dy, 0), dx, 1) == ids
        rows, cols = np.nonzero(same & (ids > 0))
        sel = (rows % stride == 0) & (cols % stride == 0)
        rows, cols = rows[sel], cols[sel]
        uv = np.stack([cols + 0.5, rows + 0.5], 1)
        rays = np.linalg.solve(k, np.concatenate([uv, np.ones((len(uv), 1))], 1).T).T
        z = ray[rows, cols] / np.linalg.norm(rays, axis=1)
        cam = rays * z[:, None]
        pts = cam @ cam2lidar[:3, :3].T + cam2lidar[:3, 3]
        for oid in np.unique(ids[rows, cols]):
            sel = ids[rows, cols] == oid
            out.append(dict(view=v, id=int(oid), uv=uv[sel], zdepth=z[sel], points=pts[sel]))
    return out


def _procrustes_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation that best maps 2D points ``a`` onto ``b`` (both centred on the box)."""
    cross = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    dot = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    return float(np.arctan2(cross, dot))


def _match_in_order(expected: np.ndarray, got: np.ndarray, tol: float = 1e-3
                    ) -> tuple[dict[int, int], float]:
    """Pair the pipeline's boxes with the original ones they came from.

    The filters (range, class) keep the order of the boxes, so box ``j`` of the augmented
    sample is the first original box after the previous pair whose centre, mapped by the
    augmentation (``expected``), lies within ``tol`` metres (relative to its distance from the
    origin). Returns ``{original: augmented}`` and the largest distance of an augmented box to
    its nearest expected centre (``inf`` when there is no original box at all).
    """
    match: dict[int, int] = {}
    start = 0
    worst = 0.0
    for j, c in enumerate(got):
        d = np.linalg.norm(expected - c[None], axis=1) if len(expected) else np.zeros(0)
        worst = max(worst, float(d.min()) if len(d) else float('inf'))
        for i in range(start, len(expected)):
            if d[i] <= tol * (1.0 + np.linalg.norm(c)):
                match[i] = j
                start = i + 1
                break
    return match, worst


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def check_case(original: dict, augmented: dict, maps: list[dict]) -> dict[str, Any]:
    """The checks of the module docstring for one sample: the loaders' ``original`` results,
    the packed ``augmented`` (``inputs``/``data_samples``) and the debug maps."""
    import torch

    from projects.GaussianLSS.gaussianlss.detectors.bev_detector import boxes_to_original_frame
    from projects.GaussianLSS.gaussianlss.geometry import unproject_pixels
    from projects.GaussianLSS.gaussianlss.structures import CameraInputs

    sample = augmented['data_samples']
    meta = sample.metainfo
    imgs = augmented['inputs']['img'].numpy().astype(np.float64)  # (N, 3, H, W)
    m = np.asarray(meta['lidar_aug_matrix'], np.float64)
    s = float(np.sqrt(abs(np.linalg.det(m[:2, :2]))))
    mirror = np.linalg.det(m[:2, :2]) < 0
    boxes_o = original['gt_bboxes_3d'].tensor.numpy().astype(np.float64)
    names_o = np.asarray(original['gt_category_names'])
    boxes_a = sample.gt_instances_3d.bboxes_3d.tensor.numpy().astype(np.float64)
    cams = CameraInputs.from_metainfo([meta], imgs.shape[0], 'cpu')
    centres_o = boxes_o[:, :3] @ m[:3, :3].T + m[:3, 3]
    match, centre_err = _match_in_order(centres_o, boxes_a[:, :3])
    objs = object_pixels(maps, original)
    rows: list[dict] = []
    colour_o, colour_a = [], []
    for obj in objs:
        local_o_all = [_box_local(obj['points'], b) for b in boxes_o]
        frac = [float(_inside(lo, b, 0.1).mean()) for lo, b in zip(local_o_all, boxes_o)]
        if not frac or max(frac) < 0.8:
            continue  # an unannotated object (or one the loaders dropped)
        i = int(np.argmax(frac))
        if i not in match:
            continue  # filtered out by the pipeline (range / class)
        j = match[i]
        v = obj['view']
        a = np.asarray(meta['img_aug_matrix'][v], np.float64)
        uv_a = obj['uv'] @ a[:2, :2].T + a[:2, 3]
        h, w = imgs.shape[2:]
        ok = (uv_a[:, 0] >= 0) & (uv_a[:, 0] < w) & (uv_a[:, 1] >= 0) & (uv_a[:, 1] < h)
        if ok.sum() < 5:
            continue
        uv_o, z, pts_o, uv_a = obj['uv'][ok], obj['zdepth'][ok], obj['points'][ok], uv_a[ok]
        src = original['img'][v]
        ci, cj = np.floor(uv_a[:, 1]).astype(int), np.floor(uv_a[:, 0]).astype(int)
        colour_o.append(src[np.floor(uv_o[:, 1]).astype(int), np.floor(uv_o[:, 0]).astype(int)]
                        .astype(np.float64))
        colour_a.append(imgs[v][:, ci, cj].T)
        lifted = unproject_pixels(
            torch.as_tensor(uv_a)[None, None].expand(1, cams.num_views, -1, -1).contiguous(),
            torch.as_tensor(z)[None, None].expand(1, cams.num_views, -1).contiguous(),
            cams.lidar2img, cams.img_aug, cams.lidar_aug)[0, v].numpy()
        local_a = _box_local(lifted, boxes_a[j], s)
        local_o = _box_local(pts_o, boxes_o[i])
        inside = float(_inside(local_a * s, boxes_a[j], 0.1 * s).mean())
        q_o = local_o[:, :2].copy()
        if mirror:
            q_o[:, 1] *= -1
        yaw_err = abs(_procrustes_angle(q_o, local_a[:, :2]))
        row = dict(view=v, box=i, pixels=int(ok.sum()), inside=inside, yaw_err=yaw_err)
        if names_o[i] in TOP_FRONT_EDGE and ok.sum() >= MIN_PIXELS:
            # top points beyond the top's front edge say the heading points backwards, points
            # as far behind the centre say it points forwards (the rest is on both readings)
            top = local_o[:, 2] > 0.85 * boxes_o[i, 5]
            edge = (TOP_FRONT_EDGE[names_o[i]] + 0.05) * boxes_o[i, 3]
            forwards = int((local_o[top, 0] < -edge).sum())
            backwards = int((local_o[top, 0] > edge).sum())
            if forwards + backwards >= 3:
                row['front_ok'] = float(forwards > backwards)
        if boxes_o.shape[1] >= 9 and np.hypot(*boxes_o[i, 7:9]) > 0.5:
            head_o = np.array([np.cos(boxes_o[i, 6]), np.sin(boxes_o[i, 6])])
            head_a = np.array([np.cos(boxes_a[j, 6]), np.sin(boxes_a[j, 6])])
            row['vel_ok'] = float(np.sign(boxes_o[i, 7:9] @ head_o)
                                  == np.sign(boxes_a[j, 7:9] @ head_a))
        rows.append(row)
    if colour_o:
        co, ca = np.concatenate(colour_o).mean(1), np.concatenate(colour_a).mean(1)
        colour_r = float(np.corrcoef(co, ca)[0, 1])
        rng = np.random.default_rng(0)
        colour_shuffled = float(np.corrcoef(co, rng.permutation(ca))[0, 1])
    else:
        colour_r = colour_shuffled = float('nan')
    inv = boxes_to_original_frame(sample.gt_instances_3d.bboxes_3d, m).tensor.numpy()
    inverse_err = 0.0
    pairs = sorted(match.items())
    if pairs:
        diff = (inv[[j for _, j in pairs]].astype(np.float64)
                - boxes_o[[i for i, _ in pairs]][:, :inv.shape[1]])
        diff[:, 6] = _wrap(diff[:, 6])
        inverse_err = float(np.abs(diff).max())

    def worst(key: str, fn) -> float:
        vals = [r[key] for r in rows if key in r]
        return float(fn(vals)) if vals else float('nan')

    return dict(objects=len(rows), inside=worst('inside', min), yaw_err=worst('yaw_err', max),
                centre_err=centre_err, front_ok=worst('front_ok', np.mean),
                vel_ok=worst('vel_ok', np.mean), inverse_err=inverse_err, colour_r=colour_r,
                colour_r_shuffled=colour_shuffled, rows=rows)


def _split_pipeline(pipeline: Sequence[dict]) -> tuple[list[dict], list[dict]]:
    loaders = [p for p in pipeline if p['type'] in LOADERS]
    rest = [p for p in pipeline if p['type'] not in LOADERS]
    if len(loaders) != 2:
        raise ValueError(f'the pipeline must load images and annotations with {LOADERS}, got '
                         f'{[p["type"] for p in pipeline]}')
    return loaders, rest


def run_case(dataset, index: int, loaders: list, rest: list, data_root: Path,
             seed: int) -> dict:
    """One sample through ``loaders`` (the original) and ``loaders + rest`` (the augmented)."""
    from mmengine.dataset import Compose

    info = dataset.get_data_info(index)
    original = Compose(loaders)(copy.deepcopy(info))
    maps = _debug_maps(data_root, original)
    if maps is None:
        raise FileNotFoundError(f'no debug maps under {data_root / "debug"}: write the set with '
                                '`tools/dataset_converters/create_synthetic_nuscenes.py '
                                '--write-debug`')
    np.random.seed(seed)
    augmented = Compose(rest)(copy.deepcopy(original))
    return check_case(original, augmented, maps)


def build_dataset(config: str | None, data_root: str):
    """The train dataset of ``config`` (or of the BEVDet quickstart config) at ``data_root``."""
    from mmdet3d.registry import DATASETS

    path = config or str(Path(__file__).resolve().parents[2]
                         / 'configs/quickstart/bevdet_quickstart_cpu.py')
    cfg = tool_utils.load_config(path, data_root=data_root)
    import projects.GaussianLSS.gaussianlss  # noqa: F401
    ds_cfg = copy.deepcopy(cfg.train_dataloader.dataset)
    while 'dataset' in ds_cfg:  # wrappers (CBGS, RepeatDataset)
        ds_cfg = ds_cfg.dataset
    return cfg, ds_cfg, DATASETS.build(ds_cfg)


def check(configs: Sequence[str], data_root: str, samples: int = 2, draws: int = 3
          ) -> list[dict]:
    """Every fixed case (on the first config's pipeline, default the BEVDet quickstart's) and
    ``draws`` draws of each config's own pipeline, on ``samples`` samples."""
    root = Path(data_root)
    out = []
    _, ds_cfg, dataset = build_dataset(configs[0] if configs else None, data_root)
    loaders, base_rest = _split_pipeline(ds_cfg.pipeline)
    tail = [p for p in base_rest if p['type'] not in ('GaussianLSSImageAug', 'GaussianLSSBEVAug')]
    indices = np.linspace(0, len(dataset) - 1, samples).round().astype(int)
    for name, (img_aug, bev_aug) in fixed_cases().items():
        for idx in indices:
            out.append(dict(case=name, sample=int(idx),
                            **run_case(dataset, int(idx), loaders, [img_aug, bev_aug] + tail,
                                       root, 0)))
    for config in configs:
        _, ds_cfg, dataset = build_dataset(config, data_root)
        loaders, rest = _split_pipeline(ds_cfg.pipeline)
        for idx in indices:
            for d in range(draws):
                out.append(dict(case=f'{Path(config).stem} draw {d}', sample=int(idx),
                                **run_case(dataset, int(idx), loaders, rest, root, d)))
    return out


COLUMNS = ('objects', 'inside', 'yaw_err', 'centre_err', 'front_ok', 'vel_ok', 'inverse_err',
           'colour_r', 'colour_r_shuffled')


def table(results: list[dict]) -> str:
    """One Markdown row per case: the worst over its samples."""
    worst = {'inside': min, 'front_ok': min, 'vel_ok': min, 'colour_r': min, 'objects': sum}
    lines = ['| case | ' + ' | '.join(COLUMNS) + ' |', '|---' * (len(COLUMNS) + 1) + '|']
    cases = list(dict.fromkeys(r['case'] for r in results))
    for case in cases:
        rs = [r for r in results if r['case'] == case]
        cells = []
        for col in COLUMNS:
            vals = [r[col] for r in rs if not (isinstance(r[col], float) and np.isnan(r[col]))]
            if not vals:
                cells.append('-')
                continue
            v = worst.get(col, max)(vals)
            cells.append(str(v) if col == 'objects' else f'{v:.3f}')
        lines.append(f'| {case} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('configs', nargs='*',
                   help='detection configs whose training pipelines to check; the fixed cases '
                        "run on the first one's (default: the fixed cases on the BEVDet "
                        'quickstart pipeline only)')
    p.add_argument('--data-root', required=True,
                   help='synthetic nuScenes written with --write-debug')
    p.add_argument('--samples', type=int, default=2)
    p.add_argument('--draws', type=int, default=3)
    p.add_argument('--out', help='write every object row as JSON here')
    args = p.parse_args(argv)
    results = check(args.configs, args.data_root, args.samples, args.draws)
    print(table(results))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
