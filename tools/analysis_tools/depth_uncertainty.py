"""Depth uncertainty against LiDAR: the predicted per-pixel depth distributions of a GaussianLSS
or LSS model compared with the LiDAR depths of the test split.

Usage::

    python tools/analysis_tools/depth_uncertainty.py CONFIG CHECKPOINT [--data-root DIR]
        [--out-dir DIR] [--max-samples N] [--opacity-weighted] [--distance-bins E0 E1 ...]
        [--batch-size B] [--seed S] [--cfg-options ...]

``CHECKPOINT`` ``none`` evaluates the randomly initialised model. Per test sample the LiDAR
points are projected into every camera's feature grid; per feature pixel holding points their
median depth is compared with the model's distribution there: AbsRel and RMSE of the mean, the
NLL under the categorical distribution and under N(mean, var), the coverage of mean +- k sigma
for k = 0.5, 1, 2, 3 (a Gaussian: 38.3, 68.3, 95.4, 99.7 %) and the sparsification curve and
AUSE, over all pixels and per camera-depth bin. ``--opacity-weighted`` (GaussianLSS) weights
each pixel by its opacity. The definitions are in
``projects/GaussianLSS/gaussianlss_tools/depth_uncertainty.py``.

Writes into ``--out-dir``: ``depth_uncertainty.md`` (the printed table),
``depth_uncertainty.json``, ``depth_calibration.png``, ``depth_error_vs_sigma.png``,
``depth_sparsification.png``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from projects.GaussianLSS.gaussianlss_tools import tool_utils


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='depth uncertainty of a model against LiDAR')
    p.add_argument('config', help='config file (GaussianLSS or LSS view transformer)')
    p.add_argument('checkpoint', help="checkpoint file, or 'none' (random init)")
    p.add_argument('--data-root', default=None, help="replace the datasets' data_root")
    p.add_argument('--out-dir', default='work_dirs/depth_uncertainty')
    p.add_argument('--max-samples', type=int, default=None,
                   help='evaluate only the first N test samples')
    p.add_argument('--opacity-weighted', action='store_true',
                   help='weight every pixel by its opacity (GaussianLSS only)')
    p.add_argument('--distance-bins', type=float, nargs='+', default=None,
                   help='edges of the camera-depth bins, metres (default: the model\'s depth '
                        'range in three equal bins)')
    p.add_argument('--batch-size', type=int, default=None, help="the test loader's batch")
    p.add_argument('--device', default='cpu')
    p.add_argument('--seed', type=int, default=0,
                   help="torch seed before building the model (what checkpoint 'none' gets)")
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides')
    args = p.parse_args(argv)
    if args.max_samples is not None and args.max_samples < 1:
        p.error('--max-samples must be >= 1')
    edges = args.distance_bins
    if edges is not None and (len(edges) < 2 or edges[0] < 0
                              or any(b <= a for a, b in zip(edges, edges[1:]))):
        p.error(f'--distance-bins must be >= 2 increasing edges >= 0, got {edges}')
    return args


def _pct(v) -> str:
    return '' if v is None else f'{100 * v:.1f}'


def _num(v) -> str:
    return '' if v is None else f'{v:.4g}'


def result_table(result: dict) -> str:
    """The Markdown table of :func:`evaluate_pairs`' result: one row per distance bin."""
    ks = result['ks']
    headers = ['depth bin', 'pixels', 'AbsRel', 'RMSE (m)', 'NLL cat', 'NLL gauss',
               'sigma rms (m)'] + [f'cov@{k:g} (%)' for k in ks] + ['AUSE', 'AUSE random']
    rows = [['Gaussian', '', '', '', '', '', ''] +
            [_pct(result['gaussian_coverage'][str(k)]) for k in ks] + ['0', '']]
    for label, m in result['metrics'].items():
        pixels = m['n_pixels'] if not result['opacity_weighted'] or not m['n_pixels'] else \
            f"{m['n_pixels']} (weight {m['weight_sum']:.4g})"
        rows.append([label, pixels, _num(m['abs_rel']), _num(m['rmse']),
                     _num(m['nll_categorical']), _num(m['nll_gaussian']), _num(m['sigma_rms'])]
                    + [_pct(m['coverage'][float(k)]) for k in ks]
                    + [_num(m['ause']), _num(m['ause_random'])])
    return tool_utils.markdown_table(headers, rows)


def result_header(result: dict, config: str, checkpoint: str) -> str:
    lid = result['lidar']
    return (f"**{Path(config).stem}** ({result['view_transform']}, checkpoint {checkpoint}): "
            f"{result['num_samples']} samples, feature grid {result['feature_size'][0]}x"
            f"{result['feature_size'][1]} (stride {result['stride'][0]:g}x"
            f"{result['stride'][1]:g}), {result['num_bins']} bins of "
            f"{result['bin_width']:.3g} m over {result['depth_range'][0]:g}-"
            f"{result['depth_range'][1]:g} m; sigma from {result['variance_source']}"
            f"{', opacity-weighted' if result['opacity_weighted'] else ''}.\n"
            f"LiDAR: {lid['points']} points, {lid['points_in_images']} in a camera image, "
            f"{lid['pixels_with_points']} feature pixels with points "
            f"({lid['points_per_pixel_mean']:.1f} points each, depth spread median "
            f"{lid['spread_median_m']:.2f} m), {lid['pixels_out_of_range']} of them beyond the "
            f"bins' range (not scored).")


def save_plots(result: dict, out_dir: Path) -> list[Path]:
    """Calibration curve, RMS error against RMS sigma, sparsification (all pixels)."""
    from projects.GaussianLSS.gaussianlss_tools.plots import line_plot

    metrics = {k: m for k, m in result['metrics'].items() if m['n_pixels']}
    cal = {label: (m['calibration_curve']['expected'], m['calibration_curve']['observed'])
           for label, m in metrics.items()}
    ks = metrics['all']['calibration_curve']['expected']
    cal['ideal (Gaussian)'] = (ks, ks)
    paths = [line_plot(cal, out_dir / 'depth_calibration.png',
                       'expected coverage of mean +- k sigma (Gaussian)',
                       'observed fraction of LiDAR depths', title='depth calibration',
                       annotate=False)]
    evs = {label: (m['error_vs_sigma']['sigma_rms'], m['error_vs_sigma']['error_rms'])
           for label, m in metrics.items()}
    top = max(max(x + y) for x, y in evs.values())
    evs['calibrated (error = sigma)'] = ([0.0, top], [0.0, top])
    paths.append(line_plot(evs, out_dir / 'depth_error_vs_sigma.png',
                           'predicted sigma, RMS per decile (m)', 'RMS error of the mean (m)',
                           title='error vs predicted sigma', annotate=False))
    sp = metrics['all']['sparsification']
    paths.append(line_plot({f"by sigma (AUSE {sp['ause']:.3g})": (sp['fractions'], sp['curve']),
                            'oracle (by true error)': (sp['fractions'], sp['oracle'])},
                           out_dir / 'depth_sparsification.png', 'fraction of pixels removed',
                           'AbsRel of the rest', title='sparsification (all pixels)',
                           annotate=False))
    return paths


def main(argv: list[str] | None = None) -> dict:
    import torch

    from projects.GaussianLSS.gaussianlss_tools import depth_uncertainty as du

    args = parse_args(argv)
    t0 = time.perf_counter()
    cfg = tool_utils.load_config(args.config, args.cfg_options, args.data_root)
    torch.manual_seed(args.seed)
    model = tool_utils.build_model(cfg, args.checkpoint, args.device)
    vt = getattr(model, 'view_transform', None)
    if args.opacity_weighted and vt is not None and not hasattr(vt, 'opacity_threshold'):
        raise ValueError(f'--opacity-weighted needs GaussianLSS opacities; the view transformer '
                         f'of {args.config} is {type(vt).__name__}')
    loader = tool_utils.build_loader(cfg, 'test', batch_size=args.batch_size,
                                     indices=args.max_samples)
    t_build = time.perf_counter() - t0
    pairs = du.collect_lidar_pairs(model, loader, args.max_samples)
    torch_s = time.perf_counter() - t0 - t_build
    edges = args.distance_bins
    if edges is None:  # bins past the depth range would stay empty: scored pixels lie inside
        lo, hi = (float(v) for v in pairs.depth_range)
        edges = [round(lo + (hi - lo) * i / 3, 1) for i in range(4)]
    result = du.evaluate_pairs(pairs, args.opacity_weighted, edges)
    result.update(config=str(args.config), checkpoint=str(args.checkpoint),
                  times=dict(build_s=t_build, predict_and_project_s=torch_s,
                             total_s=time.perf_counter() - t0))
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    text = result_header(result, args.config, args.checkpoint) + '\n\n' + result_table(result)
    print(text, flush=True)
    (out_dir / 'depth_uncertainty.md').write_text(text + '\n')
    save_plots(result, out_dir)
    result['times']['total_s'] = time.perf_counter() - t0
    tool_utils.write_json(out_dir / 'depth_uncertainty.json', result)
    print(f"total {result['times']['total_s']:.1f} s; outputs in {out_dir}", flush=True)
    return result


if __name__ == '__main__':
    main()
