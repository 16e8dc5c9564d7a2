#!/usr/bin/env bash
# Training on a Slurm cluster, one task per GPU (mmengine's slurm launcher), as mmdet3d's
# tools/slurm_train.sh:
#
#   [GPUS=16] bash tools/slurm_train.sh PARTITION JOB_NAME CONFIG WORK_DIR [train.py args]
#
# Environment: GPUS (8, tasks in all), GPUS_PER_NODE (8, or GPUS when fewer), CPUS_PER_TASK
# (5), SRUN_ARGS (extra srun options, e.g. "--quotatype=auto"), PYTHON (.venv/bin/python of
# the repository, else python). The slurm launcher needs CUDA on the nodes.
set -euo pipefail
if [[ $# -lt 4 ]]; then
  echo "usage: bash tools/slurm_train.sh PARTITION JOB_NAME CONFIG WORK_DIR [train.py args]" >&2
  exit 2
fi
HERE="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=tools/torchrun_common.sh
source "$HERE/torchrun_common.sh"
glss_srun slurm_train.sh "$1" "$2" "$HERE/train.py" "$3" --work-dir "$4" "${@:5}"
