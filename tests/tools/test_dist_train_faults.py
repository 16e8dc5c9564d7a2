"""A rank dies in distributed training (docs/reliability.md, "A rank dies in distributed
training"): tools/dist_train.sh with two CPU processes (torchrun, gloo); rank 1 ends with
``os._exit`` in epoch 2, right after its iteration 3 (the epoch-1 checkpoint is written), while
rank 0 goes on into the next iteration's gradient all-reduce, where it would wait for rank 1.

The launcher must stop within ``STOP_BOUND_S`` of the death (torchrun checks its processes
every 5 s and then stops the others) with a report that lists the failed rank and a message
that says how to go on, and ``--resume`` must then train both ranks to the end from
``epoch_1.pth``.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_dist_train import _free_port
from tool_test_helpers import write_tiny_config

REPO = Path(__file__).resolve().parents[2]
STOP_BOUND_S = 60  # documented: about 5-10 s (torchrun's monitor interval + SIGTERM)


def _dist_train(cfg: Path, work: Path, *args: str, env_extra: dict | None = None):
    env = dict(os.environ, PYTHON=sys.executable, PORT=str(_free_port()), OMP_NUM_THREADS='1',
               TRAIN_PY=str(REPO / 'tests' / 'tools' / 'dist_train_worker.py'),
               **(env_extra or {}))
    for key in ('GLSS_TEST_DIE_AFTER_ITER', 'GLSS_TEST_DIE_RANK'):
        if key not in (env_extra or {}):
            env.pop(key, None)
    proc = subprocess.run(
        ['bash', str(REPO / 'tools' / 'dist_train.sh'), str(cfg), '2', '--work-dir', str(work),
         '--cfg-options', 'train_cfg.val_interval=100', *args],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    return proc, time.time()


@pytest.mark.slow  # two torchrun launches of two processes each: ~3-6 min on 2 busy cores
def test_a_dead_rank_stops_the_run_and_resume_continues_with_both(tiny_nuscenes_root, tmp_path):
    import torch

    # 3 samples, batch 1 per rank: 2 iterations per epoch and rank, 2 epochs
    cfg = write_tiny_config(tmp_path / 'dist_tiny.py', tiny_nuscenes_root, epochs=2, train=3,
                            val=1)
    work = tmp_path / 'work'
    proc, ended = _dist_train(cfg, work, 'default_hooks.checkpoint.interval=1',
                              env_extra=dict(GLSS_TEST_DIE_AFTER_ITER='3',
                                             GLSS_TEST_DIE_RANK='1'))
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out[-3000:]
    died = re.search(r'rank 1 dies after iteration 3 at ([0-9.]+)', out)
    assert died, out[-3000:]
    assert ended - float(died.group(1)) < STOP_BOUND_S, out[-3000:]
    # torchrun's report lists the failed ranks with their exit codes: the dead rank 1 (17) and,
    # when gloo saw the closed connection before torchrun looked, rank 0 too (it can then be the
    # "Root Cause": whole-second timestamps, ties go to the lower rank)
    report = out[out.index('ChildFailedError'):]
    listed = r'rank\s*:\s*(\d+) \(local_rank: \d+\)\s*\n\s*exitcode\s*:\s*(-?\d+)'
    failed = dict(re.findall(listed, report))
    assert failed.get('1') == '17', out[-3000:]
    if '0' in failed:
        assert re.search(r'Connection (closed|reset) by peer|Broken pipe', out), out[-3000:]
    assert 'dist_train.sh: training stopped: a process failed' in out
    assert f'bash tools/dist_train.sh {cfg} 2 --work-dir {work}' in out and '--resume' in out
    assert (work / 'epoch_1.pth').is_file() and not (work / 'epoch_2.pth').exists()
    assert not list(work.glob('rank*_params.pt'))  # neither rank finished

    proc, _ = _dist_train(cfg, work, 'default_hooks.checkpoint.interval=1', '--resume')
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert 'resumed epoch: 1, iter: 2' in out
    ranks = [torch.load(work / f'rank{r}_params.pt') for r in (0, 1)]
    for r, res in enumerate(ranks):
        assert res['info'] == dict(rank=r, world_size=2, wrapped='MMDistributedDataParallel',
                                   iters=4)
    p0, p1 = ranks[0]['params'], ranks[1]['params']
    assert all(torch.equal(p0[k], p1[k]) for k in p0)
    final = torch.load(work / 'epoch_2.pth', map_location='cpu')
    assert final['meta']['iter'] == 4
    assert all(torch.equal(final['state_dict'][k], p0[k]) for k in p0)
