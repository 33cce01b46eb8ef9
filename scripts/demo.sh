#!/usr/bin/env bash
# The main job: set up if needed, start the local stack (router + every service), pick each
# object once (printing each pick's stages), save an annotated frame, stop everything.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p out
G=.venv/bin/grasp
.venv/bin/grasp-stack --log-dir out/logs --then "
  $G status &&
  $G reset --seed ${SEED:-7} --gripper ${GRIPPER:-two} &&
  $G snapshot out/frame.png &&
  $G pick cylinder && $G pick parallelepiped && $G pick toroid"
echo "saved out/frame.png (logs in out/logs)"
