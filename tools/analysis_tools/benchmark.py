"""Inference speed, peak memory and per-submodule time of a GaussianLSS model (or two).

Usage::

    python tools/analysis_tools/benchmark.py CONFIG [CHECKPOINT] [--compare CONFIG2 [CHECKPOINT2]]
        [--device cpu|cuda] [--batch-size B] [--warmup W] [--iters I] [--inputs dataset|random]
        [--data-root DIR] [--threads T] [--out-json FILE] [--out-md FILE] [--cfg-options ...]

Without a checkpoint the weights are the random initialisation (speed does not depend on
them). One batch (the first of the test dataloader, or with ``--inputs random`` random images
with the synthetic rig's nuScenes cameras, which needs no data) is moved to the device once;
then ``predict`` runs ``W`` warm-up and ``I`` timed iterations:

* **FPS** = ``B / median(t_predict)``, one predict timed end to end, no hooks attached,
  ``torch.cuda.synchronize()`` before and after on CUDA;
* **per-submodule time**: a second pass of ``I`` iterations with forward pre/post hooks on the
  stages that exist on the model (``img_backbone``, ``img_neck``, ``view_transform``,
  ``bev_decoder``/``bev_encoder``/``bev_backbone``, ``bev_neck``,
  ``bev_head``/``bbox_head``/``pts_bbox_head``, ``seg_decoder``, ``seg_head``), each
  synchronised on CUDA; reported as median ms per sample, with ``other`` = the hooked
  pass's total minus the stages (data-sample handling, post-processing);
* **peak memory**: on CUDA the allocator's ``max_memory_allocated`` over the timed loops; on
  CPU the process's peak resident set (``VmHWM``), which includes Python, the libraries
  and the weights, and also the RSS just before inference.

With ``--compare`` each config runs in its own child process (so peak memory is its own) and
the table adds the ratios first / second. Prints Markdown tables; ``--out-json`` writes all
numbers, ``--out-md`` the tables.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from projects.GaussianLSS.gaussianlss_tools import tool_utils
from projects.GaussianLSS.gaussianlss_tools.benchmark_utils import (
    dataset_batch, peak_rss_mib, random_batch, rss_mib)

# one row per group: the first attribute of the group that the model has (and is not None);
# segmentors have bev_decoder + bev_head, the detectors bev_backbone + bev_neck + bbox_head
STAGES = (('img_backbone',), ('img_neck',), ('view_transform',),
          ('bev_decoder', 'bev_encoder', 'bev_backbone'), ('bev_neck',),
          ('bev_head', 'bbox_head', 'pts_bbox_head'), ('seg_decoder',), ('seg_head',))


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='Benchmark a GaussianLSS model (FPS, memory, '
                                            'per-submodule time)')
    p.add_argument('config', help='config file')
    p.add_argument('checkpoint', nargs='?', default=None,
                   help='checkpoint (default: random initialisation)')
    p.add_argument('--compare', nargs='+', metavar=('CONFIG2', 'CHECKPOINT2'),
                   help='a second config (and checkpoint) to compare with')
    p.add_argument('--device', default=None, help="'cpu' or 'cuda' (default: cuda if available)")
    p.add_argument('--batch-size', type=int, default=1)
    p.add_argument('--warmup', type=int, default=5)
    p.add_argument('--iters', type=int, default=30)
    p.add_argument('--inputs', choices=['dataset', 'random'], default='dataset',
                   help='first test batch of the config, or random images + synthetic cameras')
    p.add_argument('--image-size', type=int, nargs=2, metavar=('H', 'W'), default=None,
                   help='image size of --inputs random (default: view_transform.image_size)')
    p.add_argument('--data-root', default=None, help='replace the datasets\' data_root')
    p.add_argument('--threads', type=int, default=None, help='torch intra-op threads')
    p.add_argument('--out-json', help='write the results to this JSON file')
    p.add_argument('--out-md', help='write the tables to this Markdown file')
    p.add_argument('--in-process', action='store_true',
                   help='with --compare, run both configs in this process (shared peak RSS)')
    p.add_argument('--cfg-options', nargs='+', action=DictAction, help='config overrides '
                   '(applied to both configs)')
    args = p.parse_args(argv)
    if args.compare is not None and len(args.compare) > 2:
        p.error('--compare takes CONFIG2 and optionally CHECKPOINT2')
    for name in ('batch_size', 'iters'):
        if getattr(args, name) < 1:
            p.error(f'--{name.replace("_", "-")} must be >= 1')
    if args.warmup < 0:
        p.error('--warmup must be >= 0')
    return args


# ---------------------------------------------------------------------------------- timing
def present_stages(model) -> list[tuple[str, Any]]:
    """(attribute, module) of the benchmarked stages the model has, in data-flow order."""
    out = []
    for names in STAGES:
        for name in names:
            mod = getattr(model, name, None)
            if mod is not None:
                out.append((name, mod))
                break
    return out


def benchmark_model(model, data: dict, device, warmup: int, iters: int) -> dict:
    """FPS, per-stage medians and peak memory of ``model.predict`` on one batch."""
    import torch

    cuda = device.type == 'cuda'

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    batch = data['inputs']['imgs'].shape[0]
    inputs, samples = data['inputs'], data['data_samples']
    rss_before = rss_mib()
    with torch.no_grad():
        for _ in range(warmup):
            model.predict(inputs, samples)
        sync()
        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
        totals = []
        for _ in range(iters):
            sync()
            t0 = time.perf_counter()
            model.predict(inputs, samples)
            sync()
            totals.append(time.perf_counter() - t0)

        stages = present_stages(model)
        spent: dict[str, float] = {}
        starts: dict[str, float] = {}
        # the aux the view transformer returned in the last hooked predict (the retention)
        returned: dict[str, Any] = {}
        handles = []
        for name, mod in stages:
            def pre(_m, _a, name=name):
                sync()
                starts[name] = time.perf_counter()

            def post(_m, _a, _o, name=name):
                sync()
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - starts[name]
                if name == 'view_transform':
                    returned['aux'] = getattr(_o, 'aux', None)

            handles += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
        per_stage: dict[str, list[float]] = {name: [] for name, _ in stages}
        hooked = []
        try:
            for _ in range(iters):
                spent.clear()
                sync()
                t0 = time.perf_counter()
                model.predict(inputs, samples)
                sync()
                hooked.append(time.perf_counter() - t0)
                for name, _ in stages:
                    per_stage[name].append(spent.get(name, 0.0))
        finally:
            for h in handles:
                h.remove()
    med = statistics.median
    ms = 1e3 / batch
    stage_ms = {name: med(v) * ms for name, v in per_stage.items()}
    other = [h - sum(per_stage[n][i] for n in per_stage) for i, h in enumerate(hooked)]
    result = dict(
        batch_size=batch, warmup=warmup, iters=iters, device=str(device),
        predict_ms_per_sample=med(totals) * ms,
        predict_ms_per_sample_min=min(totals) * ms,
        fps=batch / med(totals),
        stages_ms_per_sample=stage_ms,
        other_ms_per_sample=med(other) * ms,
        hooked_predict_ms_per_sample=med(hooked) * ms,
        num_params_m=sum(p.numel() for p in model.parameters()) / 1e6,
        stage_params_m={name: sum(p.numel() for p in mod.parameters()) / 1e6
                        for name, mod in stages})
    if cuda:
        result.update(memory_kind='cuda_max_memory_allocated',
                      peak_memory_mib=torch.cuda.max_memory_allocated(device) / 2 ** 20)
    else:
        result.update(memory_kind='process_peak_rss', peak_memory_mib=peak_rss_mib(),
                      rss_before_inference_mib=rss_before)
    aux = returned.get('aux')
    if aux is not None and getattr(aux, 'retained_fraction', None) is not None:
        result['retained_fraction'] = float(aux.retained_fraction)
    return result


def run_one(config: str, checkpoint: str | None, args: argparse.Namespace) -> dict:
    """Build, load and benchmark one config in this process."""
    import torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device or ('cuda' if torch.cuda.is_available() else 'cpu'))
    if device.type == 'cuda' and not torch.cuda.is_available():
        raise RuntimeError('--device cuda but torch.cuda.is_available() is False')
    cfg = tool_utils.load_config(config, args.cfg_options, args.data_root)
    model = tool_utils.build_model(cfg, checkpoint, str(device))
    if args.inputs == 'random':
        data = random_batch(cfg, args.batch_size, args.image_size, device)
    else:
        data = dataset_batch(cfg, model, args.batch_size)
    res = benchmark_model(model, data, device, args.warmup, args.iters)
    res.update(config=str(config), checkpoint=checkpoint, inputs=args.inputs,
               image_size=list(data['inputs']['imgs'].shape[-2:]),
               num_views=int(data['inputs']['imgs'].shape[1]),
               view_transform=type(getattr(model, 'view_transform', None)).__name__,
               torch=torch.__version__, threads=torch.get_num_threads(),
               gpu=torch.cuda.get_device_name(device) if device.type == 'cuda' else None)
    return res


def run_child(config: str, checkpoint: str | None, args: argparse.Namespace) -> dict:
    """``run_one`` in a fresh Python process (its own peak memory)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'one.json'
        cmd = [sys.executable, str(Path(__file__).resolve()), config]
        if checkpoint:
            cmd.append(checkpoint)
        cmd += ['--batch-size', str(args.batch_size), '--warmup', str(args.warmup),
                '--iters', str(args.iters), '--inputs', args.inputs, '--out-json', str(out),
                '--quiet-child']
        for flag, val in (('--device', args.device), ('--data-root', args.data_root),
                          ('--threads', args.threads)):
            if val is not None:
                cmd += [flag, str(val)]
        if args.image_size:
            cmd += ['--image-size', *map(str, args.image_size)]
        if args.cfg_options:
            cmd += ['--cfg-options'] + [f'{k}={_opt(v)}' for k, v in args.cfg_options.items()]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f'benchmark of {config} failed (rc {proc.returncode}):\n'
                               f'{proc.stderr[-3000:]}')
        return json.loads(out.read_text())['runs'][0]


def _opt(v: Any) -> str:
    """A --cfg-options value back to the command line (no spaces: DictAction splits)."""
    if isinstance(v, (list, tuple)):
        inner = ','.join(_opt(x) for x in v)
        return f'[{inner}]' if isinstance(v, list) else f'({inner},)'
    if isinstance(v, str):
        return v
    return repr(v)


# ---------------------------------------------------------------------------------- report
def _name(run: dict) -> str:
    return Path(run['config']).stem


def tables(runs: list[dict]) -> str:
    """The Markdown report of one or two runs."""
    out = []
    for r in runs:
        mem = ('CUDA allocator peak' if r['memory_kind'].startswith('cuda') else
               'process peak RSS')
        head = (f"**{_name(r)}** ({r['view_transform']}) on {r['gpu'] or 'CPU'}"
                f"{'' if r['gpu'] else ', %d thread(s)' % r['threads']}: batch "
                f"{r['batch_size']} x {r['num_views']} views at {r['image_size'][0]}x"
                f"{r['image_size'][1]}, {r['inputs']} inputs, median of {r['iters']} "
                f"iterations after {r['warmup']} warm-up")
        rows = []
        total = r['hooked_predict_ms_per_sample']
        for name, v in r['stages_ms_per_sample'].items():
            rows.append([name, v, f'{100 * v / total:.1f} %', r['stage_params_m'][name]])
        rows.append(['other (pre/post-processing)', r['other_ms_per_sample'],
                     f"{100 * r['other_ms_per_sample'] / total:.1f} %", ''])
        rows.append(['sum (hooked pass)', total, '100 %', r['num_params_m']])
        out.append(head + '\n\n' + tool_utils.markdown_table(
            ['stage', 'ms / sample', 'share', 'params (M)'], rows))
        extra = f"; RSS before inference {r['rss_before_inference_mib']:.0f} MiB" \
            if 'rss_before_inference_mib' in r else ''
        out.append(f"FPS **{r['fps']:.2f}** (predict {r['predict_ms_per_sample']:.1f} ms / "
                   f"sample, no hooks); peak memory ({mem}) **{r['peak_memory_mib']:.0f} MiB**"
                   f"{extra}" + (f"; Gaussians retained {100 * r['retained_fraction']:.1f} %"
                                 if 'retained_fraction' in r else ''))
    if len(runs) == 2:
        a, b = runs
        rows = [['FPS', a['fps'], b['fps'], a['fps'] / b['fps']],
                ['predict ms / sample', a['predict_ms_per_sample'], b['predict_ms_per_sample'],
                 a['predict_ms_per_sample'] / b['predict_ms_per_sample']],
                ['peak memory MiB', a['peak_memory_mib'], b['peak_memory_mib'],
                 a['peak_memory_mib'] / b['peak_memory_mib']]]
        for name in a['stages_ms_per_sample']:
            if name in b['stages_ms_per_sample']:
                x, y = a['stages_ms_per_sample'][name], b['stages_ms_per_sample'][name]
                rows.append([f'{name} ms', x, y, x / y if y > 0 else float('nan')])
        rows.append(['params M', a['num_params_m'], b['num_params_m'],
                     a['num_params_m'] / b['num_params_m']])
        out.append(f'Comparison (ratio = {_name(a)} / {_name(b)})\n\n' + tool_utils.markdown_table(
            ['quantity', _name(a), _name(b), 'ratio'], rows))
    return '\n\n'.join(out) + '\n'


def ratios(runs: list[dict]) -> dict:
    """first / second of FPS, predict time, peak memory and each common stage."""
    a, b = runs
    out = dict(fps=a['fps'] / b['fps'],
               predict_ms_per_sample=a['predict_ms_per_sample'] / b['predict_ms_per_sample'],
               peak_memory_mib=a['peak_memory_mib'] / b['peak_memory_mib'])
    for name, x in a['stages_ms_per_sample'].items():
        y = b['stages_ms_per_sample'].get(name)
        if y:
            out[f'{name}_ms'] = x / y
    return out


def main(argv: list[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    quiet = '--quiet-child' in argv
    if quiet:
        argv.remove('--quiet-child')
    args = parse_args(argv)
    if args.compare is None:
        runs = [run_one(args.config, args.checkpoint, args)]
    else:
        pairs = [(args.config, args.checkpoint),
                 (args.compare[0], args.compare[1] if len(args.compare) > 1 else None)]
        runner = run_one if args.in_process else run_child
        runs = [runner(c, k, args) for c, k in pairs]
    result: dict = dict(runs=runs)
    if len(runs) == 2:
        result['ratios'] = ratios(runs)
        result['ratio_of'] = f'{_name(runs[0])} / {_name(runs[1])}'
    report = tables(runs)
    if not quiet:
        print(report, flush=True)
    if args.out_json:
        tool_utils.write_json(args.out_json, result)
    if args.out_md:
        Path(args.out_md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out_md).write_text(report)
    return result


if __name__ == '__main__':
    main()
