# grasp-sim: MuJoCo renders headless through EGL (Mesa's software renderer, no GPU needed).
# Build from the repository root: docker build -f services/sim/Dockerfile .
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1 libgles2 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
COPY services/bus /app/services/bus
COPY services/robotics /app/services/robotics
COPY services/sim /app/services/sim
# each package with the dependencies its own pyproject declares, pinned by requirements.txt
RUN pip install --no-cache-dir -c requirements.txt /app/services/bus /app/services/robotics /app/services/sim
ENTRYPOINT ["grasp-sim"]
