#!/usr/bin/env bash
# The main job, from a fresh clone: sets up .venv (tools/bootstrap.sh; seconds once done),
# then runs tools/quickstart.py (synthetic nuScenes -> infos -> train -> evaluate -> picture,
# written under work_dirs/quickstart/). Arguments go to tools/quickstart.py (--help lists them).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${GLSS_VENV:-$ROOT/.venv}"

bash "$ROOT/tools/bootstrap.sh"
cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
exec "$VENV/bin/python" tools/quickstart.py "$@"
