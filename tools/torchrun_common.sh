# Shared by tools/dist_train.sh, tools/dist_test.sh, tools/slurm_train.sh and
# tools/slurm_test.sh (sourced, not run):
#   glss_python          prints the interpreter: PYTHON, else the repository's
#                        .venv/bin/python when it exists, else python
#   glss_torchrun NAME NPROC SCRIPT [script args]
# starts NPROC processes of SCRIPT with torchrun (torch.distributed.run) and mmengine's
# pytorch launcher, after checking NPROC. Environment: NNODES (1), NODE_RANK (0), MASTER_ADDR
# (127.0.0.1), PORT (29500), PYTHON (see glss_python), TORCHRUN_ARGS (extra torchrun options).
glss_root() {
  cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd
}

glss_python() {
  local root
  root="$(glss_root)"
  if [[ -n "${PYTHON:-}" ]]; then
    echo "$PYTHON"
  elif [[ -x "$root/.venv/bin/python" ]]; then
    echo "$root/.venv/bin/python"
  else
    echo python
  fi
}

glss_torchrun() {
  local name=$1 nproc=$2 script=$3
  shift 3
  if ! [[ "$nproc" =~ ^[1-9][0-9]*$ ]]; then
    echo "$name: NPROC must be a positive integer, got '$nproc'" >&2
    exit 2
  fi
  local root python
  root="$(glss_root)"
  python="$(glss_python)"
  # shellcheck disable=SC2086  # TORCHRUN_ARGS is a list of options
  PYTHONPATH="$root":${PYTHONPATH:-} \
  "$python" -m torch.distributed.run \
      --nnodes="${NNODES:-1}" \
      --node_rank="${NODE_RANK:-0}" \
      --master_addr="${MASTER_ADDR:-127.0.0.1}" \
      --nproc_per_node="$nproc" \
      --master_port="${PORT:-29500}" \
      ${TORCHRUN_ARGS:-} \
      "$script" "$@" --launcher pytorch
}

#   glss_srun NAME PARTITION JOB_NAME SCRIPT [script args]
# runs SCRIPT as one Slurm task per GPU (srun, mmengine's slurm launcher). Environment: GPUS
# (8, tasks in all), GPUS_PER_NODE (8, or GPUS when fewer), CPUS_PER_TASK (5), SRUN_ARGS
# (extra srun options), PYTHON (see glss_python).
_glss_positive() {
  if ! [[ "$3" =~ ^[1-9][0-9]*$ ]]; then
    echo "$1: $2 must be a positive integer, got '$3'" >&2
    exit 2
  fi
}

glss_srun() {
  local name=$1 partition=$2 job=$3 script=$4
  shift 4
  local gpus=${GPUS:-8} per_node cpus=${CPUS_PER_TASK:-5}
  # checked before the arithmetic below, which would read a word as a variable name
  _glss_positive "$name" GPUS "$gpus"
  per_node=${GPUS_PER_NODE:-$(( gpus < 8 ? gpus : 8 ))}
  _glss_positive "$name" GPUS_PER_NODE "$per_node"
  _glss_positive "$name" CPUS_PER_TASK "$cpus"
  local root python
  root="$(glss_root)"
  python="$(glss_python)"
  set -x
  # shellcheck disable=SC2086  # SRUN_ARGS is a list of options
  PYTHONPATH="$root":${PYTHONPATH:-} \
  srun -p "$partition" \
      --job-name="$job" \
      --gres=gpu:"$per_node" \
      --ntasks="$gpus" \
      --ntasks-per-node="$per_node" \
      --cpus-per-task="$cpus" \
      --kill-on-bad-exit=1 \
      ${SRUN_ARGS:-} \
      "$python" -u "$script" "$@" --launcher slurm
}
