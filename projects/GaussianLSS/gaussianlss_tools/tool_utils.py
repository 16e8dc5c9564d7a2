"""Shared plumbing of the command-line tools (not a CLI).

Loading a config with overrides, building a model (random init or a checkpoint) and a
dataloader without a Runner, the config of ``tools/train.py`` and ``tools/test.py``, Markdown
tables and JSON output, and :func:`load_tool`, how one tool runs another. The tools import it
as ``from projects.GaussianLSS.gaussianlss_tools import tool_utils``.
"""
from __future__ import annotations

import importlib.util
import json
import os.path as osp
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, Sequence


def load_tool(path: str | Path) -> ModuleType:
    """The tool script at ``path`` as a module: how a tool calls another tool's ``main`` or
    reads its constants, e.g. ``load_tool(REPO_ROOT / 'tools' / 'train.py').main([...])``.

    The tools are the scripts of a checkout, not an installed package: a tool run as a file
    (``python tools/analysis_tools/k_sweep.py``) has its own folder on ``sys.path``, not the
    checkout's root, so ``import tools.train`` would fail there. It loads its neighbour from
    the file instead, with no change to ``sys.path``. A module already imported from that
    file (``tools.train`` in the tests) is that module; otherwise the file is loaded once and
    kept in ``sys.modules``.
    """
    path = osp.realpath(str(path))
    if not osp.isfile(path):
        raise FileNotFoundError(f'tool not found: {path}')
    for module in list(sys.modules.values()):
        file = getattr(module, '__file__', None)
        if file and osp.basename(file) == osp.basename(path) and osp.realpath(file) == path:
            return module
    name = '_gaussianlss_tool_' + ''.join(c if c.isalnum() else '_' for c in path)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def load_config(path: str | Path, cfg_options: dict | None = None, data_root: str | None = None):
    """The config at ``path`` with ``cfg_options`` merged, its custom imports done and the
    default scope set.

    Args:
        path: config file.
        cfg_options: ``--cfg-options`` overrides (key -> value).
        data_root: if given, the dataset root (see :func:`set_data_root`).
    """
    from mmengine.config import Config
    from mmengine.registry import init_default_scope

    if not osp.isfile(str(path)):
        raise FileNotFoundError(f'config file not found: {path}')
    cfg = Config.fromfile(str(path))
    if cfg_options:
        cfg.merge_from_dict(cfg_options)
    if data_root is not None:
        set_data_root(cfg, data_root)
    init_default_scope(cfg.get('default_scope', 'mmdet3d'))
    return cfg


def build_model(cfg, checkpoint: str | None = None, device: str = 'cpu'):
    """The config's model on ``device`` in eval mode: initialised weights, then the
    checkpoint's if given (``None`` or ``'none'``: random init)."""
    import torch
    from mmdet3d.registry import MODELS
    from mmengine.runner import load_checkpoint

    import logging

    from mmengine.logging import MMLogger

    model = MODELS.build(cfg.model)
    logger = MMLogger.get_current_instance()
    level = logger.level
    logger.setLevel(logging.WARNING)  # init_weights logs every parameter at INFO
    try:
        model.init_weights()
    finally:
        logger.setLevel(level)
    if checkpoint not in (None, '', 'none'):
        if not osp.isfile(checkpoint):
            raise FileNotFoundError(f'checkpoint file not found: {checkpoint}')
        load_checkpoint(model, checkpoint, map_location='cpu', strict=False, logger='silent')
    model.to(torch.device(device))
    model.eval()
    return model


def build_loader(cfg, split: str = 'test', batch_size: int | None = None,
                 indices: Sequence[int] | int | None = None, shuffle: bool = False):
    """A dataloader of ``{split}_dataloader`` with no worker processes.

    Args:
        cfg: the config.
        split: 'train', 'val' or 'test'.
        batch_size: overrides the config's batch size.
        indices: keep only these dataset indices (or the first ``indices`` samples).
        shuffle: shuffle the samples (the config's sampler otherwise decides).
    """
    import copy

    from mmengine.runner import Runner

    key = f'{split}_dataloader'
    if key not in cfg:
        raise KeyError(f'the config has no {key}')
    dl = copy.deepcopy(cfg[key])
    dl.num_workers = 0
    dl.persistent_workers = False
    dl.pop('prefetch_factor', None)
    if batch_size is not None:
        dl.batch_size = int(batch_size)
    if indices is not None:
        dl.dataset.indices = indices if isinstance(indices, int) else list(indices)
    dl.sampler = dict(type='DefaultSampler', shuffle=shuffle)
    return Runner.build_dataloader(dl)


def cfg_option_strings(options: dict) -> list[str]:
    """A dict of overrides as the ``key=value`` strings of ``--cfg-options`` (lists and tuples
    in mmengine's ``DictAction`` syntax)."""
    def fmt(v):
        if isinstance(v, list):
            return '[' + ','.join(fmt(x) for x in v) + ']'
        if isinstance(v, tuple):
            return '(' + ','.join(fmt(x) for x in v) + ',)'
        return v if isinstance(v, str) else repr(v)

    return [f'{k}={fmt(v)}' for k, v in options.items()]


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table; floats printed with 4 significant digits."""
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f'{v:.4g}'
        return str(v)

    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '|'.join('---' for _ in headers) + '|']
    lines += ['| ' + ' | '.join(fmt(v) for v in r) + ' |' for r in rows]
    return '\n'.join(lines)


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, creating the folder."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(obj, indent=2))
    return p


def setup_cpu_distributed(cfg) -> bool:
    """Make ``launcher='pytorch'`` work on a machine without CUDA (gloo on CPU).

    mmengine's PyTorch launcher calls ``torch.cuda.set_device`` and wraps the model in DDP
    with ``device_ids=[LOCAL_RANK]``; both fail without a GPU. Here the process group is
    initialised with gloo from torchrun's environment (``MASTER_ADDR``, ``MASTER_PORT``,
    ``RANK``, ``WORLD_SIZE``) before the Runner is built (the Runner then skips its own
    initialisation), with ``env_cfg.dist_cfg.timeout`` (seconds) as its collective timeout,
    and the model wrapper gets ``device_ids=None`` (CPU DDP). With CUDA, or another launcher,
    nothing changes.

    Returns:
        True if it set up CPU distributed training.
    """
    import datetime

    import torch
    import torch.distributed as dist

    if cfg.get('launcher', 'none') != 'pytorch' or torch.cuda.is_available():
        return False
    if cfg.get('sync_bn', None):
        raise ValueError('--sync_bn needs CUDA devices (SyncBatchNorm has no CPU kernel); '
                         'this machine has none')
    dist_cfg = cfg.get('env_cfg', {}).get('dist_cfg', {})
    backend = dist_cfg.get('backend', 'gloo')
    if backend != 'gloo':
        backend = 'gloo'  # nccl needs GPUs; the config's choice is for GPU machines
    # the collective timeout (seconds), as mmengine's init_dist reads it: how long a rank
    # waits for a peer that hangs (docs/reliability.md)
    timeout = dist_cfg.get('timeout', None)
    kwargs = {} if timeout is None else dict(timeout=datetime.timedelta(seconds=timeout))
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, **kwargs)
    wrapper = dict(cfg.get('model_wrapper_cfg', None) or {})
    wrapper.setdefault('type', 'MMDistributedDataParallel')
    wrapper.setdefault('broadcast_buffers', False)
    wrapper.setdefault('find_unused_parameters', cfg.get('find_unused_parameters', False))
    wrapper['device_ids'] = None
    cfg.model_wrapper_cfg = wrapper
    return True


_DATALOADERS = ('train_dataloader', 'val_dataloader', 'test_dataloader')
_EVALUATORS = ('val_evaluator', 'test_evaluator')


def _as_root(path: str) -> str:
    return osp.normpath(str(path)) + '/'


def _datasets(node):
    """The dataset dicts of a dataloader's ``dataset``, wrappers (``dataset``/``datasets``)
    included."""
    if isinstance(node, dict):
        yield node
        yield from _datasets(node.get('dataset'))
        for child in node.get('datasets', None) or []:
            yield from _datasets(child)


def set_data_root(cfg, data_root: str) -> list[str]:
    """Point the config at another dataset root (``--data-root``).

    The old roots are the config's ``data_root`` variable and the ``data_root`` of every
    dataset of the train/val/test dataloaders (wrappers included). Every ``data_root`` or
    ``ann_file`` string of the dataloaders and evaluators that is an old root or lies inside
    one moves to the same place under the new root: the datasets' roots, the evaluators'
    ``data_root``/``ann_file`` of ``NuScenesMetric`` and the map stages' ``data_root`` in the
    pipelines (full paths, not relative to the dataset). Paths elsewhere, and the datasets'
    relative ``ann_file``, stay.

    Returns:
        the dotted keys that changed.
    """
    if not str(data_root).strip():
        raise ValueError('--data-root must not be empty')
    new = _as_root(data_root)
    old = set()
    if cfg.get('data_root'):
        old.add(_as_root(cfg.data_root))
    for key in _DATALOADERS:
        for ds in _datasets((cfg.get(key) or {}).get('dataset')):
            if ds.get('data_root'):
                old.add(_as_root(ds['data_root']))
    if not old:
        raise ValueError('--data-root: the config names no data_root to replace (neither a '
                         '`data_root` variable nor a dataset with one)')
    old.discard(new)  # the config's own root given again: nothing moves
    changed = []

    def reroot(value: str) -> str | None:
        path = osp.normpath(value)
        for root in sorted(old, key=len, reverse=True):  # the innermost root first
            if path == root[:-1]:
                return new
            if path.startswith(root):
                return new + path[len(root):]
        return None

    def walk(node, where: str) -> None:
        items = node.items() if isinstance(node, dict) else enumerate(node) \
            if isinstance(node, (list, tuple)) else ()
        for k, v in items:
            if k in ('data_root', 'ann_file') and isinstance(v, str):
                moved = reroot(v)
                if moved is not None and moved != v:
                    node[k] = moved
                    changed.append(f'{where}.{k}')
            elif isinstance(v, (dict, list)):
                walk(v, f'{where}.{k}')

    cfg.data_root = new
    for key in _DATALOADERS + _EVALUATORS:
        if cfg.get(key) is not None:
            walk(cfg[key], key)
    return changed


def runner_config(config_path: str, launcher: str, cfg_options: dict | None,
                  work_dir: str | None, data_root: str | None = None):
    """The config of ``tools/train.py`` / ``tools/test.py``: the file, ``--launcher``,
    ``--cfg-options`` merged, ``--data-root`` (:func:`set_data_root`), then the work dir
    (``--work-dir``, else the config's, else ``./work_dirs/<config name>``). The detection
    submission follows the work dir through the config's ``GaussianLSSResultsDirHook``."""
    from mmengine.config import Config

    if not osp.isfile(config_path):
        raise FileNotFoundError(f'config file not found: {config_path}')
    cfg = Config.fromfile(config_path)
    cfg.launcher = launcher
    if cfg_options is not None:
        cfg.merge_from_dict(cfg_options)
    if data_root is not None:
        set_data_root(cfg, data_root)
    if work_dir is not None:
        cfg.work_dir = work_dir
    elif cfg.get('work_dir', None) is None:
        cfg.work_dir = osp.join('./work_dirs', osp.splitext(osp.basename(config_path))[0])
    return cfg
