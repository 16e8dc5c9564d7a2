"""A tools/train.py stand-in for tools/dist_train.sh (``TRAIN_PY``) in the distributed test.

Takes train.py's command line and trains with train.py's own pieces (``parse_args``,
``build_cfg``, the CPU-distributed setup), plus a hook that keeps the parameters at the start
of training; at the end it saves this rank's initial and trained parameters to
``<work_dir>/rank<RANK>_params.pt`` so the test can compare the ranks.

A simulated crash for the fault tests: with ``GLSS_TEST_DIE_AFTER_ITER=N`` the process ends
with ``os._exit(GLSS_TEST_DIE_CODE)`` (default 17) right after training iteration ``N`` (its
hooks, checkpoints included, have run), on rank ``GLSS_TEST_DIE_RANK`` only when that is set.
No cleanup runs, as after a SIGKILL. Without ``--launcher`` it trains in one process (rank 0).
"""
from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _params(model) -> dict:
    model = model.module if hasattr(model, 'module') else model
    return {k: v.detach().cpu().clone() for k, v in model.named_parameters()}


def main() -> None:
    import torch
    import torch.distributed as dist
    from mmengine.hooks import Hook
    from mmengine.runner import Runner

    spec = importlib.util.spec_from_file_location('glss_train_tool', REPO / 'tools' / 'train.py')
    train = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train)
    cfg = train.build_cfg(train.parse_args(sys.argv[1:]))
    train._cpu_distributed(cfg)
    runner = Runner.from_cfg(cfg)
    snapshot = {}

    class KeepInitialParams(Hook):
        def before_train(self, runner) -> None:  # after the weights are initialised
            snapshot.update(_params(runner.model))

    class DieAfterIter(Hook):
        def __init__(self, at: int, rank: str | None, code: int) -> None:
            self.at, self.rank, self.code = at, rank, code

        def after_train_iter(self, runner, batch_idx, data_batch=None, outputs=None) -> None:
            if runner.iter + 1 == self.at and self.rank in (None, os.environ.get('RANK', '0')):
                print(f'dist_train_worker: rank {os.environ.get("RANK", "0")} dies after '
                      f'iteration {self.at} at {time.time():.3f}', file=sys.stderr, flush=True)
                os._exit(self.code)

    runner.register_hook(KeepInitialParams(), priority='VERY_LOW')
    if os.environ.get('GLSS_TEST_DIE_AFTER_ITER'):
        runner.register_hook(DieAfterIter(int(os.environ['GLSS_TEST_DIE_AFTER_ITER']),
                                          os.environ.get('GLSS_TEST_DIE_RANK'),
                                          int(os.environ.get('GLSS_TEST_DIE_CODE', '17'))),
                             priority='LOWEST')  # after the checkpoint hooks
    runner.train()
    rank = os.environ.get('RANK', '0')
    world_size = dist.get_world_size() if dist.is_initialized() else 1
    info = dict(rank=int(rank), world_size=world_size,
                wrapped=type(runner.model).__name__, iters=runner.iter)
    torch.save(dict(params=_params(runner.model), initial=snapshot, info=info),
               Path(runner.work_dir) / f'rank{rank}_params.pt')


if __name__ == '__main__':
    main()
