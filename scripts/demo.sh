#!/usr/bin/env bash
# The main job: set up if needed, start the local stack (router + every service), save a PNG
# of a frame from the running simulator, print which services are alive, stop everything.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
mkdir -p out
.venv/bin/grasp-stack --log-dir out/logs --then \
  ".venv/bin/grasp status && .venv/bin/grasp reset --seed ${SEED:-7} && .venv/bin/grasp snapshot out/frame.png"
echo "saved out/frame.png"
