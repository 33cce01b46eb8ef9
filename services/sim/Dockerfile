# grasp-sim: MuJoCo renders headless through EGL (Mesa's software renderer, no GPU needed).
# Build from the repository root: docker build -f services/sim/Dockerfile .
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1 libgles2 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
RUN grep -E '^(eclipse-zenoh|mujoco|numpy|opencv-python-headless|msgspec|tqdm|pycocotools)==' requirements.txt > req-sim.txt \
 && pip install --no-cache-dir -r req-sim.txt
COPY services/bus /app/services/bus
COPY services/sim /app/services/sim
RUN pip install --no-cache-dir --no-deps /app/services/bus /app/services/sim
ENTRYPOINT ["grasp-sim"]
