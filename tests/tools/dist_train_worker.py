"""A tools/train.py stand-in for tools/dist_train.sh (``TRAIN_PY``) in the distributed test.

Takes train.py's command line and trains with train.py's own pieces (``parse_args``,
``build_cfg``, the CPU-distributed setup), plus a hook that keeps the parameters at the start
of training; at the end it saves this rank's initial and trained parameters to
``<work_dir>/rank<RANK>_params.pt`` so the test can compare the ranks."""
from __future__ import annotations

import importlib.util
import os
import sys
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

    runner.register_hook(KeepInitialParams(), priority='VERY_LOW')
    runner.train()
    info = dict(rank=int(os.environ['RANK']), world_size=dist.get_world_size(),
                wrapped=type(runner.model).__name__, iters=runner.iter)
    torch.save(dict(params=_params(runner.model), initial=snapshot, info=info),
               Path(runner.work_dir) / f"rank{os.environ['RANK']}_params.pt")


if __name__ == '__main__':
    main()
