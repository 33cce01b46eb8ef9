#!/usr/bin/env bash
# Bus round trips and bytes per pick (GraspResult.bus) on a local fast stack: 12 picks,
# every object with every gripper, without and with place-back. One JSON line per pick.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
exec "${PYTHON:-.venv/bin/python}" scripts/measure_round_trips.py "$@"
