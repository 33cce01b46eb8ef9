# grasp-detector: Faster R-CNN on CPU with the shipped weights, or the classic OpenCV
# detector (--model classic): one image serves both.
# Build from the repository root (after docker/base.Dockerfile):
#   docker build -f services/detector/Dockerfile -t zgrasp/grasp-detector:0.1.0 .
ARG BASE_IMAGE=zgrasp/base:0.1.0
FROM ${BASE_IMAGE}
ENV GRASP_ZENOH_CONNECT=tcp/zenoh:7447
COPY services/bus /app/services/bus
COPY services/runtime /app/services/runtime
COPY services/ops /app/services/ops
COPY services/robotics /app/services/robotics
COPY services/detector /app/services/detector
# each package with the dependencies its own pyproject declares (already in the base layer),
# pinned by requirements.txt; built with the base layer's setuptools (no index needed)
RUN pip install --no-build-isolation -c /opt/requirements.txt /app/services/bus /app/services/runtime /app/services/ops /app/services/robotics /app/services/detector && rm -rf /app/services/*/build
USER grasp
HEALTHCHECK --interval=10s --timeout=8s --start-period=60s --retries=3 \
  CMD ["python", "-m", "grasp_ops.healthcheck", "detector"]
ENTRYPOINT ["grasp-detector"]
