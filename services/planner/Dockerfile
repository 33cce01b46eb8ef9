# grasp-planner: kinematics, Ruckig trajectories and the pick task. No torch, no rendering.
# Build from the repository root: docker build -f services/planner/Dockerfile .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
COPY services/bus /app/services/bus
COPY services/robotics /app/services/robotics
COPY services/planner /app/services/planner
# each package with the dependencies its own pyproject declares, pinned by requirements.txt
RUN pip install --no-cache-dir -c requirements.txt /app/services/bus /app/services/robotics /app/services/planner
ENTRYPOINT ["grasp-planner"]
