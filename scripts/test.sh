#!/usr/bin/env bash
# The test command: set up if needed, lint, validate compose, run every test.
set -euo pipefail
cd "$(dirname "$0")/.."
GRASP_NEED_COMPOSE=1 GRASP_NEED_BROWSER=1 bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/ruff check .
.venv/bin/ruff format --check .
if command -v docker-compose >/dev/null 2>&1; then
  docker-compose -f docker-compose.yml config -q && echo "docker-compose.yml: valid"
  docker-compose -f docker-compose.yml -f docker-compose.open.yml config -q && echo "docker-compose.open.yml: valid"
  docker-compose -f docker-compose.yml -f docker-compose.local.yml -f docker-compose.open.yml config -q &&
    echo "docker-compose.local.yml (+ open): valid"
else
  echo "docker-compose not installed: compose file not validated" >&2
  [ "${CI:-}" = true ] && exit 1
fi
exec .venv/bin/python -m pytest "$@"
