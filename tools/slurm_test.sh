#!/usr/bin/env bash
# Evaluation on a Slurm cluster, one task per GPU (mmengine's slurm launcher), as mmdet3d's
# tools/slurm_test.sh:
#
#   [GPUS=8] bash tools/slurm_test.sh PARTITION JOB_NAME CONFIG CHECKPOINT [test.py args]
#
# Environment: GPUS, GPUS_PER_NODE, CPUS_PER_TASK, SRUN_ARGS, PYTHON as for
# tools/slurm_train.sh.
set -euo pipefail
if [[ $# -lt 4 ]]; then
  echo "usage: bash tools/slurm_test.sh PARTITION JOB_NAME CONFIG CHECKPOINT [test.py args]" >&2
  exit 2
fi
HERE="$(cd "$(dirname "$0")" && pwd)"
# shellcheck source=tools/torchrun_common.sh
source "$HERE/torchrun_common.sh"
glss_srun slurm_test.sh "$1" "$2" "$HERE/test.py" "$3" "$4" "${@:5}"
