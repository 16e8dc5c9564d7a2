"""Speed of the exported models: PyTorch eager, torch.compile and ONNX Runtime, in one run.

Usage::

    python tools/analysis_tools/benchmark_onnx.py [--model CONFIG [CHECKPOINT]] ...
        [--backends eager compile ort ort-standard] [--blend alpha|sum] [--batch-size B]
        [--warmup W] [--iters I] [--threads T] [--data-root DIR] [--compile-backend NAME]
        [--timeout S] [--work-dir DIR] [--in-process] [--out-json FILE] [--out-md FILE]
        [--cfg-options key=value ...]

Each ``--model`` (default: the segmentation quickstart
``configs/quickstart/gaussianlss_quickstart_cpu.py`` and the paper-size
``configs/gaussianlss/gaussianlss_effb4_224x480_vehicle.py``) is built with its backbone's
``pretrained`` switched off, so nothing is downloaded, and with CHECKPOINT's weights if given
(the random initialisation otherwise: speed does not depend on the weights beyond how many
Gaussians pass the opacity filter, which the table reports). One batch of ``B`` samples is
made once: random images with the synthetic rig's six nuScenes cameras, or with
``--data-root`` the first test batch of the config (through its data preprocessor). The
model is exported to ONNX with the splat as the custom node and, where the model has
``blend='sum'``, in standard operators only (``--splat standard``); ``--blend sum`` switches
every model to sum blending so that the last row is measured (the default models use
``alpha``, for which that row says ``n/a``). Then every backend runs the same network on the
same inputs (the export wrapper: images and camera matrices in, the head's raw maps out):

* ``eager``: PyTorch eager under ``torch.no_grad()``;
* ``compile``: ``torch.compile`` of the same module (``--compile-backend``, default
  ``inductor``); where it does not work on this torch the row says ``failed: <reason>``;
* ``ort``: ONNX Runtime (CPU) on the file with the ``gaussian_lss`` custom node, which runs
  through the op's custom-op library;
* ``ort-standard``: ONNX Runtime on the standard-operators file (``blend='sum'`` only).

Per backend: one first call (timed on its own: it includes torch.compile's compilation), ``W``
warm-up calls, then ``I`` timed calls; the latency is the median over them divided by ``B``.
Each backend runs in its own child process (as ``benchmark.py --compare`` does), so the
**peak memory**, the process's peak resident set (``VmHWM``: Python, the libraries, the
weights or the session, the activations), is that backend's own; ``RSS at start`` is the
child's resident set once torch and numpy are imported, before anything backend-specific (the
torch children then import mmdet3d and the plugin and build the model; the ONNX Runtime
children load onnx, onnxruntime and the op's libraries, not mmdet3d or the plugin, through
``gaussianlss_ops.onnx.create_session``). The ratios are to eager in the same run;
``max abs diff`` compares every output with eager's. ``--threads`` (default: the CPUs this
process may use) sets torch's intra-op threads and ONNX Runtime's. ``--in-process`` runs every
backend in this process instead (faster, for tests; the peak memory is then cumulative, not
per backend).

Prints Markdown tables; ``--out-json`` writes every number, ``--out-md`` the tables;
``--work-dir`` keeps the exported files (default: a temporary folder).
docs/benchmarks/deployment.md.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from projects.GaussianLSS.gaussianlss_tools import tool_utils
from projects.GaussianLSS.gaussianlss_tools.benchmark_utils import (dataset_batch, machine,
                                                                    peak_rss_mib, random_batch,
                                                                    rss_mib)

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_MODELS = (REPO_ROOT / 'configs' / 'quickstart' / 'gaussianlss_quickstart_cpu.py',
                  REPO_ROOT / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_vehicle.py')
BACKENDS = ('eager', 'compile', 'ort', 'ort-standard')
TORCH_BACKENDS = ('eager', 'compile')
#: the ONNX file each ONNX Runtime backend runs (export_onnx's ``splat``)
SPLAT = {'ort': 'custom', 'ort-standard': 'standard'}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    p = argparse.ArgumentParser(description='Latency and peak memory of a GaussianLSS model '
                                            'in PyTorch eager, torch.compile and ONNX Runtime')
    p.add_argument('--model', nargs='+', action='append', metavar=('CONFIG', 'CHECKPOINT'),
                   help='a config and optionally its checkpoint (repeat for several models; '
                        'default: the quickstart and the paper-size 224x480 vehicle model, '
                        'random init)')
    p.add_argument('--backends', nargs='+', choices=BACKENDS, default=list(BACKENDS),
                   help='what to measure (default: all)')
    p.add_argument('--blend', choices=['alpha', 'sum'], default=None,
                   help="override model.view_transform.blend ('sum' makes the standard-"
                        "operators export possible)")
    p.add_argument('--batch-size', type=int, default=1)
    p.add_argument('--warmup', type=int, default=5)
    p.add_argument('--iters', type=int, default=30)
    p.add_argument('--threads', type=int, default=None,
                   help='torch and ONNX Runtime intra-op threads (default: the usable CPUs)')
    p.add_argument('--data-root', default=None,
                   help='inputs: the first test batch of the config with this data root '
                        '(default: random images with the synthetic rig\'s cameras)')
    p.add_argument('--compile-backend', default='inductor',
                   help='torch.compile backend (default: inductor)')
    p.add_argument('--timeout', type=float, default=3600,
                   help='seconds one backend may take in its child process (default: 3600)')
    p.add_argument('--work-dir', default=None,
                   help='keep the exported files, inputs and weights here (default: a '
                        'temporary folder)')
    p.add_argument('--in-process', action='store_true',
                   help='run every backend in this process (peak memory then cumulative)')
    p.add_argument('--out-json', help='write every number to this JSON file')
    p.add_argument('--out-md', help='write the tables to this Markdown file')
    p.add_argument('--cfg-options', nargs='+', action=DictAction,
                   help='config overrides (applied to every model)')
    args = p.parse_args(argv)
    for m in args.model or []:
        if len(m) > 2:
            p.error('--model takes CONFIG and optionally CHECKPOINT')
    for name in ('batch_size', 'iters'):
        if getattr(args, name) < 1:
            p.error(f'--{name.replace("_", "-")} must be >= 1')
    if args.warmup < 0:
        p.error('--warmup must be >= 0')
    if args.threads is None:
        args.threads = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') \
            else (os.cpu_count() or 1)
    if args.threads < 1:
        p.error('--threads must be >= 1')
    args.backends = [b for b in BACKENDS if b in args.backends]
    return args


# ------------------------------------------------------------------------ one backend (child)
def _reason(err: BaseException) -> str:
    """One line for the table: the exception's type and the first line of its message."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    text = f'{type(err).__name__}: {lines[0] if lines else ""}'.rstrip(': ')
    return text if len(text) <= 200 else text[:197] + '...'


def _torch_call(spec: dict, feed: dict):
    """The export wrapper of the model (eager, or ``torch.compile``-d) on the inputs."""
    import torch

    from projects.GaussianLSS.gaussianlss_tools.deployment import INPUT_NAMES, export_module

    cfg = tool_utils.load_config(spec['config'])
    module = export_module(tool_utils.build_model(cfg, spec['weights']))
    if spec['backend'] == 'compile':
        module = torch.compile(module, backend=spec['compile_backend'])
    inputs = [torch.from_numpy(feed[k]) for k in INPUT_NAMES]

    def call():
        return [t.numpy() for t in module(*inputs)]
    return call


def _ort_call(spec: dict, feed: dict):
    """An ONNX Runtime session on the exported file (``gaussianlss_ops.onnx.create_session``:
    the custom-op library registered when the graph has the custom node)."""
    from gaussianlss_ops.onnx import create_session

    session = create_session(spec['onnx'], spec['threads'])
    return lambda: session.run(None, feed)


def measure(spec: dict) -> dict:
    """Latency and peak memory of one backend on the saved inputs (see the module doc)."""
    import numpy as np
    import torch

    torch.set_num_threads(spec['threads'])
    with np.load(spec['inputs']) as f:
        feed = {k: f[k] for k in f.files}
    batch = int(feed['imgs'].shape[0])
    rss_start = rss_mib()
    res: dict[str, Any] = dict(rss_start_mib=rss_start)
    try:
        t0 = time.perf_counter()
        call = _torch_call(spec, feed) if spec['backend'] in TORCH_BACKENDS else \
            _ort_call(spec, feed)
        res['setup_s'] = time.perf_counter() - t0
        with torch.no_grad():
            t0 = time.perf_counter()
            outputs = call()
            res['first_call_s'] = time.perf_counter() - t0
            for _ in range(spec['warmup']):
                call()
            times = []
            for _ in range(spec['iters']):
                t0 = time.perf_counter()
                call()
                times.append(time.perf_counter() - t0)
    except Exception as err:  # torch.compile on torch 2.1 fails in many ways: report it
        res.update(status='failed', reason=_reason(err), peak_rss_mib=peak_rss_mib())
        return res
    np.savez(spec['outputs'], *[np.asarray(o) for o in outputs])
    res.update(status='ok', ms_per_sample=statistics.median(times) * 1e3 / batch,
               ms_per_sample_min=min(times) * 1e3 / batch, peak_rss_mib=peak_rss_mib(),
               torch_threads=torch.get_num_threads())
    return res


def run_child(spec: dict, timeout: float) -> dict:
    """:func:`measure` in a fresh Python process (its own peak memory)."""
    folder = Path(spec['outputs']).parent
    spec_path = folder / f"{spec['backend']}.spec.json"
    result_path = folder / f"{spec['backend']}.result.json"
    spec_path.write_text(json.dumps(dict(spec, result=str(result_path))))
    cmd = [sys.executable, str(Path(__file__).resolve()), '--child', str(spec_path)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(status='failed', reason=f'timed out after {timeout:g} s (--timeout)')
    if proc.returncode != 0 or not result_path.is_file():
        tail = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        return dict(status='failed', reason=f'child exited with {proc.returncode}: '
                    f'{tail[-1].strip()[:200] if tail else "no message"}')
    return json.loads(result_path.read_text())


def child_main(spec_path: str) -> None:
    spec = json.loads(Path(spec_path).read_text())
    Path(spec['result']).write_text(json.dumps(measure(spec)))


# ------------------------------------------------------------------------------- one model
def _disable_pretrained(cfg) -> bool:
    """Switch the image backbone's ``pretrained`` off (nothing downloaded); whether it was on."""
    backbone = cfg.model.get('img_backbone')
    if backbone is not None and backbone.get('pretrained'):
        backbone['pretrained'] = False
        return True
    return False


def _export(model, inputs, path: Path, splat: str, meta: dict) -> dict:
    from projects.GaussianLSS.gaussianlss_tools.deployment import export_onnx

    t0 = time.perf_counter()
    try:
        export_onnx(model, inputs, path, splat=splat, metadata=meta)
    except Exception as err:
        return dict(status='failed', reason=f'export: {_reason(err)}')
    return dict(status='ok', seconds=time.perf_counter() - t0,
                mib=path.stat().st_size / 2 ** 20, path=str(path))


def benchmark_model(index: int, config: str, checkpoint: str | None, args: argparse.Namespace,
                    work: Path) -> dict:
    """Build, export and measure one model on every backend of ``args.backends``."""
    import numpy as np
    import torch

    from projects.GaussianLSS.gaussianlss_tools.deployment import (
        INPUT_NAMES, check_splat_mode, export_module, inputs_from_data, model_kind)

    options = dict(args.cfg_options or {})
    if args.blend is not None:
        options['model.view_transform.blend'] = args.blend
    cfg = tool_utils.load_config(config, options, args.data_root)
    pretrained_off = _disable_pretrained(cfg)
    name = Path(config).stem
    folder = work / f'{index:02d}_{name}'
    folder.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    model = tool_utils.build_model(cfg, checkpoint)
    kind = model_kind(model)
    data = dataset_batch(cfg, model, args.batch_size) if args.data_root else \
        random_batch(cfg, args.batch_size, None, 'cpu')
    returned: dict = {}  # the aux the view transformer returns (the Gaussians kept)
    hook = model.view_transform.register_forward_hook(
        lambda _m, _i, out: returned.update(aux=getattr(out, 'aux', None)))
    with torch.no_grad():
        inputs = inputs_from_data(data)
        export_module(model)(*inputs)  # the Gaussians the filter keeps on these inputs
    hook.remove()
    retained = getattr(returned.get('aux'), 'retained_fraction', None)
    params_m = sum(p.numel() for p in model.parameters()) / 1e6
    # what the children load: the same config, weights and inputs
    cfg.dump(str(folder / 'config.py'))
    torch.save(dict(state_dict=model.state_dict(), meta={}), folder / 'weights.pth')
    np.savez(folder / 'inputs.npz', **{k: t.cpu().numpy() for k, t in zip(INPUT_NAMES, inputs)})

    blend = getattr(model.view_transform, 'blend', None)
    exports: dict[str, dict] = {}
    results: dict[str, dict] = {}
    for backend in args.backends:
        if backend in SPLAT:
            splat = SPLAT[backend]
            try:
                check_splat_mode(model, splat)
            except ValueError:
                results[backend] = dict(status='n/a', reason=f"blend={blend!r}: standard "
                                        "operators need blend='sum' (--blend sum)")
                continue
            exports[splat] = _export(model, inputs, folder / f'{name}_{splat}.onnx', splat,
                                     dict(config=str(config), checkpoint=str(checkpoint)))
            if exports[splat]['status'] != 'ok':
                results[backend] = dict(exports[splat])
    del model
    for backend in args.backends:
        if backend in results:
            continue
        spec = dict(backend=backend, config=str(folder / 'config.py'),
                    weights=str(folder / 'weights.pth'), inputs=str(folder / 'inputs.npz'),
                    onnx=exports.get(SPLAT.get(backend), {}).get('path'),
                    outputs=str(folder / f'{backend}.outputs.npz'), threads=args.threads,
                    warmup=args.warmup, iters=args.iters, compile_backend=args.compile_backend)
        print(f'benchmark_onnx: {name}: {backend} ...', file=sys.stderr, flush=True)
        results[backend] = measure(spec) if args.in_process else run_child(spec, args.timeout)
    results = {b: results[b] for b in args.backends}
    _compare(results, folder)
    imgs = inputs[0]
    return dict(
        name=name, config=str(config), checkpoint=checkpoint, kind=kind, blend=blend,
        backbone_pretrained_switched_off=pretrained_off,
        inputs='dataset' if args.data_root else 'random', data_root=args.data_root,
        batch_size=int(imgs.shape[0]), num_views=int(imgs.shape[1]),
        image_size=[int(imgs.shape[-2]), int(imgs.shape[-1])],
        bev_scales=list((cfg.model.get('view_transform') or {}).get('bev_scales') or ()),
        params_m=params_m,
        retained_fraction=None if retained is None else float(retained),
        exports=exports, backends=results)


def _compare(results: dict[str, dict], folder: Path) -> None:
    """Ratios to eager and the largest output difference from eager's, in place."""
    import numpy as np

    eager = results.get('eager', {})
    ref = None
    if eager.get('status') == 'ok':
        with np.load(folder / 'eager.outputs.npz') as f:
            ref = [f[k] for k in f.files]
    for backend, r in results.items():
        if r.get('status') != 'ok' or ref is None:
            continue
        r['latency_vs_eager'] = r['ms_per_sample'] / eager['ms_per_sample']
        r['peak_rss_vs_eager'] = r['peak_rss_mib'] / eager['peak_rss_mib']
        with np.load(folder / f'{backend}.outputs.npz') as f:
            outs = [f[k] for k in f.files]
        if len(outs) != len(ref):
            r['max_abs_diff_vs_eager'] = float('nan')
            continue
        r['max_abs_diff_vs_eager'] = max((float(np.abs(a.astype(np.float64) - b).max())
                                          for a, b in zip(outs, ref) if a.size), default=0.0)


# ---------------------------------------------------------------------------------- report
def _label(backend: str, compile_backend: str) -> str:
    return {'eager': 'PyTorch eager', 'compile': f'torch.compile ({compile_backend})',
            'ort': 'ONNX Runtime, custom node',
            'ort-standard': 'ONNX Runtime, standard operators only'}[backend]


def _num(v: Any, fmt: str) -> str:
    return '' if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def tables(result: dict) -> str:
    """The Markdown report."""
    s = result['settings']
    m = result['machine']
    where = ('one process for all backends (--in-process): peak RSS cumulative' if
             s['in_process'] else 'each backend in its own process')
    out = [f"CPU: {m['cpu']} ({m['cpu_capability']}), {s['threads']} thread(s); torch "
           f"{m['torch']}, onnxruntime {s['onnxruntime']}; median of {s['iters']} "
           f"iterations after {s['warmup']} warm-up (and one first call); {where}"]
    headers = ['backend', 'ms / sample', 'latency / eager', 'first call s', 'peak RSS MiB',
               'peak RSS / eager', 'RSS at start MiB', 'max abs diff vs eager']
    for r in result['models']:
        weights = f"checkpoint {r['checkpoint']}" if r['checkpoint'] else 'random init'
        inputs = (f"first test batch of {r['data_root']}" if r['inputs'] == 'dataset' else
                  "random images, the synthetic rig's nuScenes cameras")
        kept = '' if r['retained_fraction'] is None else \
            f", Gaussians kept by the opacity filter {100 * r['retained_fraction']:.1f} %"
        exports = ', '.join(f"{k} {e['mib']:.1f} MiB (export {e['seconds']:.0f} s)"
                            for k, e in r['exports'].items() if e['status'] == 'ok')
        head = (f"**{r['name']}** ({r['kind']}, blend {r['blend']}, {weights}, "
                f"{r['params_m']:.2f} M parameters): batch {r['batch_size']} x "
                f"{r['num_views']} views at {r['image_size'][0]}x{r['image_size'][1]}, "
                f"BEV {'/'.join(map(str, r['bev_scales'])) or '?'}; {inputs}{kept}"
                + (f'; ONNX files: {exports}' if exports else ''))
        rows = []
        for backend, b in r['backends'].items():
            label = _label(backend, s['compile_backend'])
            if b['status'] != 'ok':
                text = f"{b['status']}: {b['reason']}".replace('|', '/')
                rows.append([label, text] + [''] * (len(headers) - 2))
                continue
            rows.append([label, _num(b['ms_per_sample'], '.1f'),
                         _num(b.get('latency_vs_eager'), '.2f'),
                         _num(b['first_call_s'], '.2f'), _num(b['peak_rss_mib'], '.0f'),
                         _num(b.get('peak_rss_vs_eager'), '.2f'),
                         _num(b['rss_start_mib'], '.0f'),
                         _num(b.get('max_abs_diff_vs_eager'), '.2g')])
        out.append(head + '\n\n' + tool_utils.markdown_table(headers, rows))
    return '\n\n'.join(out) + '\n'


def main(argv: list[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--child']:  # internal: one backend from a spec file (run_child)
        child_main(argv[1])
        return {}
    args = parse_args(argv)
    import onnxruntime

    models = [(m[0], m[1] if len(m) > 1 else None) for m in args.model] if args.model else \
        [(str(c), None) for c in DEFAULT_MODELS]
    for config, checkpoint in models:  # fail before any work
        if not os.path.isfile(config):
            raise FileNotFoundError(f'config file not found: {config}')
        if checkpoint not in (None, 'none') and not os.path.isfile(checkpoint):
            raise FileNotFoundError(f'checkpoint file not found: {checkpoint}')
    with tempfile.TemporaryDirectory(prefix='benchmark_onnx_') as tmp:
        work = Path(args.work_dir) if args.work_dir else Path(tmp)
        runs = [benchmark_model(i, c, None if k == 'none' else k, args, work)
                for i, (c, k) in enumerate(models)]
    result = dict(
        settings=dict(backends=args.backends, batch_size=args.batch_size, warmup=args.warmup,
                      iters=args.iters, threads=args.threads, blend=args.blend,
                      compile_backend=args.compile_backend, in_process=args.in_process,
                      inputs='dataset' if args.data_root else 'random',
                      onnxruntime=onnxruntime.__version__),
        machine=machine(), models=runs)
    report = tables(result)
    print(report, flush=True)
    if args.out_json:
        tool_utils.write_json(args.out_json, result)
    if args.out_md:
        Path(args.out_md).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out_md).write_text(report)
    return result


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError) as err:
        print(f'benchmark_onnx.py: error: {err}', file=sys.stderr)
        sys.exit(2)
