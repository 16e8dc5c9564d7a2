#!/usr/bin/env bash
# Multi-process training with torchrun (torch.distributed.run) and mmengine's pytorch launcher.
#
#   bash tools/dist_train.sh CONFIG NPROC [args of tools/train.py, e.g. --sync-bn torch]
#
# NPROC processes on this node (one per GPU; on a machine without CUDA they train on CPU with
# gloo). Multi-node: run the same command on every node with
#   NNODES=2 NODE_RANK=0|1 MASTER_ADDR=<node 0 address> PORT=29500
# Environment: NNODES (1), NODE_RANK (0), MASTER_ADDR (127.0.0.1), PORT (29500), PYTHON
# (python), TRAIN_PY (tools/train.py; another script with train.py's command line, e.g. a
# wrapper that also records something per rank), TORCHRUN_ARGS (extra torchrun options).
set -euo pipefail
if [[ $# -lt 2 ]]; then
  echo "usage: bash tools/dist_train.sh CONFIG NPROC [train.py args]" >&2
  exit 2
fi
CONFIG=$1
NPROC=$2
if ! [[ "$NPROC" =~ ^[1-9][0-9]*$ ]]; then
  echo "dist_train.sh: NPROC must be a positive integer, got '$NPROC'" >&2
  exit 2
fi
NNODES=${NNODES:-1}
NODE_RANK=${NODE_RANK:-0}
PORT=${PORT:-29500}
MASTER_ADDR=${MASTER_ADDR:-"127.0.0.1"}
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PYTHON=${PYTHON:-python}
TRAIN_PY=${TRAIN_PY:-"$ROOT/tools/train.py"}

# shellcheck disable=SC2086  # TORCHRUN_ARGS is a list of options
PYTHONPATH="$ROOT":${PYTHONPATH:-} \
"$PYTHON" -m torch.distributed.run \
    --nnodes="$NNODES" \
    --node_rank="$NODE_RANK" \
    --master_addr="$MASTER_ADDR" \
    --nproc_per_node="$NPROC" \
    --master_port="$PORT" \
    ${TORCHRUN_ARGS:-} \
    "$TRAIN_PY" \
    "$CONFIG" \
    --launcher pytorch "${@:3}"
