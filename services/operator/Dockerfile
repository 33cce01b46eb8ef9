# grasp-operator: the `grasp` CLI, e.g. `docker compose run --rm grasp-operator status`.
# Build from the repository root: docker build -f services/operator/Dockerfile .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
COPY services/bus /app/services/bus
COPY services/robotics /app/services/robotics
COPY services/operator /app/services/operator
# each package with the dependencies its own pyproject declares, pinned by requirements.txt
RUN pip install --no-cache-dir -c requirements.txt /app/services/bus /app/services/robotics /app/services/operator
WORKDIR /work
ENTRYPOINT ["grasp"]
