#!/usr/bin/env bash
# Multi-process training with torchrun (torch.distributed.run) and mmengine's pytorch launcher.
#
#   bash tools/dist_train.sh CONFIG NPROC [args of tools/train.py, e.g. --sync-bn torch]
#
# NPROC processes on this node (one per GPU; on a machine without CUDA they train on CPU with
# gloo). Multi-node: run the same command on every node with
#   NNODES=2 NODE_RANK=0|1 MASTER_ADDR=<node 0 address> PORT=29500
# Environment: NNODES (1), NODE_RANK (0), MASTER_ADDR (127.0.0.1), PORT (29500), PYTHON
# (.venv/bin/python of the repository, else python), TRAIN_PY (tools/train.py; another script
# with train.py's command line, e.g. a wrapper that also records something per rank),
# TORCHRUN_ARGS (extra torchrun options).
#
# When a process fails (an error, or killed), torchrun stops the others within seconds and
# lists the failed ranks with their exit codes (a peer that failed in a collective because of
# the death can be listed too, even as "Root Cause"); a process that hangs instead is stopped by
# the collective timeout of the others (env_cfg.dist_cfg.timeout, 1800 s in
# configs/_base_/default_runtime.py). This script then names the exit status and how to go
# on from the last checkpoint (docs/reliability.md, "A rank dies in distributed training").
set -euo pipefail
if [[ $# -lt 2 ]]; then
  echo "usage: bash tools/dist_train.sh CONFIG NPROC [train.py args]" >&2
  exit 2
fi
HERE="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=tools/torchrun_common.sh
source "$HERE/torchrun_common.sh"
status=0
glss_torchrun dist_train.sh "$2" "${TRAIN_PY:-$HERE/train.py}" "$1" "${@:3}" || status=$?
if [[ $status -ne 0 ]]; then
  echo "dist_train.sh: training stopped: a process failed (torchrun exit status $status; the" \
       "report above lists the failed ranks and their exit codes). Continue from the last" \
       "checkpoint of the work dir on all $2 processes with:" \
       "bash tools/dist_train.sh $* --resume" >&2
fi
exit $status
