"""tools/dist_train.sh: two CPU processes (torchrun, gloo) train the tiny synthetic set for a
few iterations and end with the same weights."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from tool_test_helpers import write_tiny_config

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _train_two_ranks(cfg: Path, work: Path, *options: str, timeout: int = 600) -> list:
    """tools/dist_train.sh CONFIG 2 with the recording worker; returns each rank's record."""
    import torch

    env = dict(os.environ, PYTHON=sys.executable, PORT=str(_free_port()), OMP_NUM_THREADS='1',
               TRAIN_PY=str(REPO / 'tests' / 'tools' / 'dist_train_worker.py'))
    proc = subprocess.run(
        ['bash', str(REPO / 'tools' / 'dist_train.sh'), str(cfg), '2', '--work-dir', str(work),
         '--cfg-options', 'train_cfg.val_interval=100', 'randomness.seed=0', *options],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return [torch.load(work / f'rank{r}_params.pt') for r in (0, 1)]


@pytest.mark.slow  # two fresh processes importing the mmdet3d stack: ~2-5 min on 2 busy cores
def test_two_gloo_ranks_end_with_the_same_weights(tiny_nuscenes_root, tmp_path):
    import torch

    # 3 training samples, batch 1 per rank, 2 epochs: 2 iterations per epoch and rank
    # (DistributedSampler pads 3 to 4)
    cfg = write_tiny_config(tmp_path / 'dist_tiny.py', tiny_nuscenes_root, epochs=2, train=3, val=1)
    work = tmp_path / 'work'
    ranks = _train_two_ranks(cfg, work)
    for r, res in enumerate(ranks):
        assert res['info'] == dict(rank=r, world_size=2, wrapped='MMDistributedDataParallel',
                                   iters=4)
    p0, p1 = ranks[0]['params'], ranks[1]['params']
    assert p0.keys() == p1.keys() and len(p0) > 50
    for name in p0:
        assert torch.equal(p0[name], p1[name]), f'{name} differs between the ranks'
    # the ranks started equal and the weights did train
    i0, i1 = ranks[0]['initial'], ranks[1]['initial']
    assert all(torch.equal(i0[k], i1[k]) for k in i0)
    assert any(not torch.equal(i0[k], p0[k]) for k in p0)
    # rank 0's checkpoint holds the final weights
    ckpt = torch.load(work / 'epoch_2.pth', map_location='cpu')['state_dict']
    assert all(torch.equal(ckpt[k], p0[k]) for k in p0)


@pytest.mark.slow  # EfficientNet-B4, six 224x480 cameras, 200x200 BEV: ~1-2 min per rank
def test_two_gloo_ranks_train_the_paper_vehicle_config(tiny_nuscenes_root, tmp_path):
    """The paper's 224x480 vehicle config (not the quickstart model) through dist_train.sh:
    with the backbone's unused stride-32 stages this stopped at its second iteration (DDP:
    "parameters that were not used in producing loss")."""
    import torch

    base = REPO / 'configs' / 'gaussianlss' / 'gaussianlss_effb4_224x480_vehicle.py'
    cfg = write_tiny_config(tmp_path / 'dist_vehicle.py', tiny_nuscenes_root, base=str(base),
                            epochs=1, train=3, val=1)
    ranks = _train_two_ranks(cfg, tmp_path / 'work', 'custom_hooks=[]',
                             'default_hooks.checkpoint.save_best=None',
                             'model.img_backbone.pretrained=False', timeout=900)
    for r, res in enumerate(ranks):
        assert res['info'] == dict(rank=r, world_size=2, wrapped='MMDistributedDataParallel',
                                   iters=2)
    p0, p1 = ranks[0]['params'], ranks[1]['params']
    assert all(torch.equal(p0[k], p1[k]) for k in p0)
    assert any(not torch.equal(ranks[0]['initial'][k], p0[k]) for k in p0)


def test_dist_train_sh_rejects_bad_nproc():
    proc = subprocess.run(['bash', str(REPO / 'tools' / 'dist_train.sh'), 'cfg.py', 'two'],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and 'NPROC must be a positive integer' in proc.stderr
    proc = subprocess.run(['bash', str(REPO / 'tools' / 'dist_train.sh')], capture_output=True,
                          text=True)
    assert proc.returncode == 2 and 'usage' in proc.stderr


@pytest.mark.parametrize('script', ['dist_train.sh', 'dist_test.sh', 'torchrun_common.sh',
                                    'slurm_train.sh', 'slurm_test.sh'])
def test_scripts_are_valid_bash(script):
    assert subprocess.run(['bash', '-n', str(REPO / 'tools' / script)]).returncode == 0
