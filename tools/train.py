"""Train a GaussianLSS model with mmengine's Runner (the command line of mmdet3d 1.4).

Usage::

    python tools/train.py CONFIG [--work-dir DIR] [--data-root DIR] [--resume [CKPT]] [--amp]
        [--auto-scale-lr] [--sync-bn torch|mmcv] [--cfg-options key=value ...]
        [--launcher pytorch]

e.g. ``python tools/train.py configs/quickstart/gaussianlss_quickstart_cpu.py``, or the LSS
baseline with ``configs/quickstart/lss_quickstart_cpu.py`` (the ``lss_*`` configs swap only
the view transformer). Multi-GPU:
``bash tools/dist_train.sh CONFIG GPUS`` (torchrun; on a machine without CUDA the ranks run
on CPU with gloo). It runs from any working directory: the configs'
``custom_imports`` (``projects.GaussianLSS.gaussianlss``) and ``gaussianlss_ops`` import from
the installed checkout, or the one on ``PYTHONPATH`` (see tools/__init__.py). ``--amp`` needs
a CUDA device (mmengine's ``AmpOptimWrapper``); without one train.py stops before building
the Runner.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys

from projects.GaussianLSS.gaussianlss_tools import tool_utils  # the code train.py and test.py share


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from mmengine.config import DictAction

    parser = argparse.ArgumentParser(description='Train a GaussianLSS BEV model')
    parser.add_argument('config', help='train config file path')
    parser.add_argument('--work-dir', help='folder for logs and checkpoints')
    parser.add_argument('--data-root', help='dataset root replacing the config\'s (datasets, '
                        'and the evaluators\' files inside it)')
    parser.add_argument('--amp', action='store_true',
                        help='automatic mixed precision (AmpOptimWrapper, dynamic loss scale)')
    parser.add_argument('--sync_bn', '--sync-bn', choices=['none', 'torch', 'mmcv'],
                        default='none',
                        help='convert BatchNorm layers to SyncBatchNorm (multi-GPU)')
    parser.add_argument('--auto-scale-lr', action='store_true',
                        help='scale the lr by total batch / auto_scale_lr.base_batch_size')
    parser.add_argument('--resume', nargs='?', type=str, const='auto',
                        help='resume from CKPT, or from the latest checkpoint of the work '
                             'dir when no path is given')
    parser.add_argument('--cfg-options', nargs='+', action=DictAction,
                        help='override config keys, e.g. model.view_transform.type='
                             'LSSBaselineTransform train_cfg.max_epochs=2')
    parser.add_argument('--launcher', choices=['none', 'pytorch', 'slurm', 'mpi'],
                        default='none', help='job launcher')
    # torch >= 2.0 launchers pass --local-rank
    parser.add_argument('--local_rank', '--local-rank', type=int, default=0)
    args = parser.parse_args(argv)
    if 'LOCAL_RANK' not in os.environ:
        os.environ['LOCAL_RANK'] = str(args.local_rank)
    return args


def amp_device_available() -> bool:
    """Whether mmengine's ``AmpOptimWrapper`` can be built here (the devices it accepts)."""
    from mmengine.device import (is_cuda_available, is_mlu_available, is_musa_available,
                                 is_npu_available)

    return (is_cuda_available() or is_npu_available() or is_mlu_available() or
            is_musa_available())


def check_amp_device(cfg, from_flag: bool) -> None:
    """Stop mixed precision on a machine without CUDA with a message saying what to do.

    mmengine's ``AmpOptimWrapper`` asserts a device when the Runner builds it, after the
    model and dataloaders, with a message that names neither ``--amp`` nor the config.
    """
    if amp_device_available():
        return
    if from_flag:
        raise ValueError('--amp: AmpOptimWrapper (mixed precision) needs a CUDA device and '
                         'this machine has none; drop --amp, or train a _cpu config (e.g. '
                         'configs/quickstart/*_cpu.py) in full precision')
    if cfg.optim_wrapper.get('type', 'OptimWrapper') == 'AmpOptimWrapper':
        raise ValueError('the config trains with optim_wrapper.type=AmpOptimWrapper (mixed '
                         'precision), which needs a CUDA device, and this machine has none; '
                         'train its _cpu variant (e.g. configs/detection/'
                         'gaussianlss_r50_256x704_official_nus-mini_cpu.py) or a '
                         'configs/quickstart/*_cpu.py config')


def build_cfg(args: argparse.Namespace):
    """The config with the command-line overrides applied."""
    from mmengine.logging import print_log

    cfg = tool_utils.runner_config(args.config, args.launcher, args.cfg_options, args.work_dir,
                                   args.data_root)
    check_amp_device(cfg, from_flag=args.amp)
    if args.amp:
        if cfg.optim_wrapper.get('type', 'OptimWrapper') == 'AmpOptimWrapper':
            print_log('AMP training is already enabled in the config.', logger='current',
                      level=logging.WARNING)
        elif cfg.optim_wrapper.get('type', 'OptimWrapper') != 'OptimWrapper':
            raise ValueError('--amp needs optim_wrapper.type OptimWrapper, got '
                             f'{cfg.optim_wrapper.type}')
        else:
            cfg.optim_wrapper.type = 'AmpOptimWrapper'
            cfg.optim_wrapper.loss_scale = 'dynamic'
    if args.sync_bn != 'none':
        cfg.sync_bn = args.sync_bn
    if args.auto_scale_lr:
        if 'auto_scale_lr' not in cfg or 'base_batch_size' not in cfg.auto_scale_lr:
            raise ValueError('--auto-scale-lr needs auto_scale_lr.base_batch_size in the config')
        cfg.auto_scale_lr.enable = True
    if args.resume == 'auto':
        cfg.resume = True
        cfg.load_from = None
    elif args.resume is not None:
        cfg.resume = True
        cfg.load_from = args.resume
    return cfg


def _cpu_distributed(cfg) -> None:
    """``--launcher pytorch`` without CUDA: gloo process group and CPU DDP (see
    ``gaussianlss_tools/tool_utils.setup_cpu_distributed``)."""
    tool_utils.setup_cpu_distributed(cfg)


def main(argv: list[str] | None = None):
    args = parse_args(argv)
    from mmengine.registry import RUNNERS
    from mmengine.runner import Runner

    cfg = build_cfg(args)
    _cpu_distributed(cfg)
    runner = Runner.from_cfg(cfg) if 'runner_type' not in cfg else RUNNERS.build(cfg)
    runner.train()
    return runner


if __name__ == '__main__':
    try:
        main()
    except (FileNotFoundError, ValueError) as err:
        print(f'train.py: error: {err}', file=sys.stderr)
        sys.exit(2)
