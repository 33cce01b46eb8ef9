# The project's own Zenoh router (grasp_ops.router) as an image, for machines that cannot
# pull eclipse/zenoh (docker-compose.local.yml uses it; users get the official one).
#   docker build -f docker/router.Dockerfile -t zgrasp/router:0.1.0 .
ARG BASE_IMAGE=zgrasp/base:0.1.0
FROM ${BASE_IMAGE}
COPY services/bus /app/services/bus
COPY services/runtime /app/services/runtime
COPY services/ops /app/services/ops
RUN pip install --no-build-isolation -c /opt/requirements.txt /app/services/bus /app/services/runtime /app/services/ops
USER grasp
HEALTHCHECK --interval=10s --timeout=8s --start-period=20s --retries=3 \
  CMD ["python", "-m", "grasp_ops.healthcheck", "router"]
ENTRYPOINT ["grasp-router"]
