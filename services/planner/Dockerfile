# grasp-planner: kinematics, Ruckig trajectories and the pick task. No torch, no rendering.
# Build from the repository root: docker build -f services/planner/Dockerfile .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
RUN grep -E '^(eclipse-zenoh|numpy|opencv-python-headless|msgspec|ruckig)==' requirements.txt > req-planner.txt \
 && pip install --no-cache-dir -r req-planner.txt
COPY services/bus /app/services/bus
COPY services/planner /app/services/planner
RUN pip install --no-cache-dir --no-deps /app/services/bus /app/services/planner
ENTRYPOINT ["grasp-planner"]
