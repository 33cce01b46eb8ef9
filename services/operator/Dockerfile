# grasp-operator: the `grasp` CLI, e.g. `docker compose run --rm grasp-operator status`.
# Build from the repository root: docker build -f services/operator/Dockerfile .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
RUN grep -E '^(eclipse-zenoh|numpy|opencv-python-headless|msgspec)==' requirements.txt > req-op.txt \
 && pip install --no-cache-dir -r req-op.txt
COPY services/bus /app/services/bus
COPY services/operator /app/services/operator
RUN pip install --no-cache-dir --no-deps /app/services/bus /app/services/operator
WORKDIR /work
ENTRYPOINT ["grasp"]
