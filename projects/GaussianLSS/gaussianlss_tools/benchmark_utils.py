"""What the benchmark tools share: their inputs, the process's memory counters, the machine.

- :func:`random_batch`: random normalised images with the synthetic rig's six nuScenes
  cameras (no data needed); :func:`dataset_batch`: the first test batch of a config. Both
  preprocessed, as ``model.predict`` takes them (``tools/analysis_tools/benchmark.py``), and
  as :func:`projects.GaussianLSS.gaussianlss_tools.deployment.export.inputs_from_data` turns them
  into the ONNX inputs (``tools/analysis_tools/benchmark_onnx.py``);
- :func:`rss_mib`, :func:`peak_rss_mib`: this process's resident set now and at its peak;
- :func:`machine`: the CPU and torch's kernel level, what a timing depends on besides the
  code.

Imports nothing heavy at module level: a child process that measures ONNX Runtime alone
loads neither mmdet3d nor the plugin through this module.
"""
from __future__ import annotations

import os
import platform
import resource
from pathlib import Path

from . import tool_utils

__all__ = ['random_batch', 'dataset_batch', 'rss_mib', 'peak_rss_mib', 'machine']


# ---------------------------------------------------------------------------------- inputs
def random_batch(cfg, batch_size: int, image_size: tuple[int, int] | None, device) -> dict:
    """A preprocessed batch: random normalised images (B, 6, 3, H, W) and data samples with
    the synthetic rig's six nuScenes cameras scaled to ``image_size`` (H, W; default: the
    config's ``model.view_transform.image_size``). The images come from a fixed seed, so two
    processes get the same batch."""
    import numpy as np
    import torch
    from mmdet3d.structures import Box3DMode, Det3DDataSample, LiDARInstance3DBoxes

    from projects.GaussianLSS.nuscenes_synthetic import LIDAR_CHANNEL, build_rig

    if image_size is None:
        image_size = cfg.model.get('view_transform', {}).get('image_size')
    if image_size is None:
        raise ValueError('--inputs random needs --image-size H W (the config\'s '
                         'model.view_transform.image_size is not set)')
    h, w = (int(v) for v in image_size)
    rig = build_rig((w, h))
    lidar2ego = rig[LIDAR_CHANNEL].sensor2ego
    order = cfg.get('camera_order', None) or [c for c in rig if c != LIDAR_CHANNEL]
    cam2img, lidar2cam = [], []
    for ch in order:
        k = np.eye(4)
        k[:3, :3] = rig[ch].intrinsic
        cam2img.append(k)
        lidar2cam.append(np.linalg.inv(rig[ch].sensor2ego) @ lidar2ego)
    cam2img, lidar2cam = np.stack(cam2img), np.stack(lidar2cam)
    n = len(order)
    meta = dict(cam2img=cam2img, lidar2cam=lidar2cam, lidar2img=cam2img @ lidar2cam,
                cam2lidar=np.linalg.inv(lidar2cam), img_aug_matrix=np.tile(np.eye(4), (n, 1, 1)),
                lidar_aug_matrix=np.eye(4), img_shape=(h, w), pad_shape=(h, w), num_views=n,
                # the detectors' box heads decode into these
                box_type_3d=LiDARInstance3DBoxes, box_mode_3d=Box3DMode.LIDAR)
    samples = []
    for _ in range(batch_size):
        s = Det3DDataSample()
        s.set_metainfo(dict(meta))
        samples.append(s)
    g = torch.Generator().manual_seed(0)
    imgs = torch.randn(batch_size, n, 3, h, w, generator=g).to(device)
    return dict(inputs=dict(imgs=imgs), data_samples=samples)


def dataset_batch(cfg, model, batch_size: int) -> dict:
    """The first test batch, preprocessed (on the model's device)."""
    import torch

    loader = tool_utils.build_loader(cfg, 'test', batch_size=batch_size)
    data = next(iter(loader))
    with torch.no_grad():
        return model.data_preprocessor(data, False)


# ---------------------------------------------------------------------------------- memory
def _proc_status_mib(key: str) -> float | None:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in MiB; None off Linux."""
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith(key + ':'):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def rss_mib() -> float:
    """Current resident set size of this process, MiB (0 where /proc is missing)."""
    return _proc_status_mib('VmRSS') or 0.0


def peak_rss_mib() -> float:
    """Peak resident set size of this process, MiB: ``VmHWM`` (the same counters as
    ``VmRSS``), else ``ru_maxrss`` (KiB on Linux)."""
    hwm = _proc_status_mib('VmHWM')
    return hwm if hwm is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# --------------------------------------------------------------------------------- machine
def machine() -> dict:
    """What a run's numbers depend on besides the code: CPU model, torch's kernel level."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return dict(cpu=cpu, cpu_capability=torch.backends.cpu.get_cpu_capability(),
                isa_env={k: os.environ[k] for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA',
                                                    'GAUSSIAN_LSS_CPU_ISA') if k in os.environ},
                cpu_count=os.cpu_count(), torch=torch.__version__)
