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
if [ "${GRASP_NEED_BROWSER:-0}" = 1 ]; then  # the console's browser test: headless Chromium
  command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
  command -v chromedriver >/dev/null 2>&1 || need_apt+=(chromium-driver)
fi
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "bootstrap: apt-get install ${need_apt[*]}"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
  else
    echo "bootstrap: please install ${need_apt[*]} (needs root)" >&2
  fi
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv

services=(services/bus services/runtime services/ops services/robotics services/sim services/operator)
for s in services/detector services/detector-train services/angle services/planner; do
  [ -f "$s/pyproject.toml" ] && services+=("$s")
done
stamp=.venv/.zgrasp-stamp
want=$(cat requirements.txt "${services[@]/%//pyproject.toml}" | sha256sum | cut -d' ' -f1)
quiet() {  # run a command; show its output only if it fails
  local log
  log=$(mktemp)
  if ! "$@" >"$log" 2>&1; then
    grep -v '^WARNING: Location' "$log" | tail -n 40 >&2
    rm -f "$log"
    echo "bootstrap: failed: $*" >&2
    exit 1
  fi
  rm -f "$log"
}
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "bootstrap: installing requirements and services into .venv (first run takes a few minutes)"
  quiet .venv/bin/python -m pip install --upgrade pip
  quiet .venv/bin/python -m pip install -r requirements.txt
  editable=()
  for s in "${services[@]}"; do editable+=(-e "$s"); done
  quiet .venv/bin/python -m pip install --no-deps "${editable[@]}"
  .venv/bin/python -c "import grasp_bus, grasp_runtime, grasp_ops, grasp_robotics, grasp_sim, grasp_operator, torch, mujoco, zenoh"
  echo "$want" > "$stamp"
fi
