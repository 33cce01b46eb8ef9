#!/usr/bin/env bash
# Set up a fresh machine: system libraries for headless rendering, .venv at the repository
# root with every pinned requirement and every service installed in editable mode.
# Idempotent and quick when nothing changed (a stamp keyed by the requirement files).
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
ldconfig -p | grep -q 'libEGL.so.1' || need_apt+=(libegl1 libegl-mesa0 libgl1 libgles2)
if ! command -v docker-compose >/dev/null 2>&1 && [ "${GRASP_NEED_COMPOSE:-0}" = 1 ]; then
  need_apt+=(docker-compose)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "bootstrap: apt-get install ${need_apt[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}" >/dev/null
  else
    echo "bootstrap: please install ${need_apt[*]} (needs root)" >&2
  fi
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv

services=(services/bus services/sim services/operator)
for s in services/detector services/angle services/planner; do
  [ -f "$s/pyproject.toml" ] && services+=("$s")
done
stamp=.venv/.zgrasp-stamp
want=$(cat requirements.txt "${services[@]/%//pyproject.toml}" | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
  .venv/bin/python -m pip install -q -r requirements.txt 2>&1 | grep -v '^WARNING: Location' || true
  editable=()
  for s in "${services[@]}"; do editable+=(-e "$s"); done
  .venv/bin/python -m pip install -q --no-deps "${editable[@]}" 2>&1 | grep -v -E '^WARNING: Location|WheelFile|^\s*!!|^\s*$|\*\*\*|SetuptoolsDeprecation|Please |See |deprecated|#' || true
  .venv/bin/python -c "import grasp_bus, grasp_sim, grasp_operator, torch, mujoco, zenoh" 
  echo "$want" > "$stamp"
fi
