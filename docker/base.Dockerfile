# zgrasp base: Python 3.11, the GL libraries MuJoCo's headless EGL renderer needs, and every
# heavy dependency (torch and torchvision CPU builds, mujoco, zenoh, opencv, ...) in /opt/venv,
# installed once so the five service images share this layer.
#   docker build -f docker/base.Dockerfile -t zgrasp/base:0.1.0 .
# Machines without a registry build it from their own Debian base and package index through
# the build arguments (scripts/test-compose.sh shows how); nothing here needs editing.
ARG BASE=python:3.11-slim
FROM ${BASE}
# where pip finds torch/torchvision (the CPU wheels), and any further pip flags
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG PIP_EXTRA_ARGS=""
# a CA bundle for pip inside the build (empty: the image's own)
ARG PIP_CERT=""
ENV PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 MUJOCO_GL=egl \
    GRASP_INSTANCE_FILE=/tmp/grasp-instance
RUN if ! [ -e /usr/lib/x86_64-linux-gnu/libEGL.so.1 ] && command -v apt-get >/dev/null; then \
      apt-get update && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1 libgles2 libglib2.0-0 procps \
      && rm -rf /var/lib/apt/lists/*; \
    fi \
 && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
COPY requirements.txt /opt/requirements.txt
# the runtime pins (the test and lint tools are not shipped)
RUN if [ -n "$PIP_CERT" ]; then export PIP_CERT; else unset PIP_CERT; fi \
 && grep -v -E '^(pytest|pytest-timeout|hypothesis|selenium|ruff)==' /opt/requirements.txt > /opt/runtime.txt \
 && pip install --extra-index-url "$TORCH_INDEX_URL" $PIP_EXTRA_ARGS -r /opt/runtime.txt \
 && useradd --uid 10001 --create-home --shell /usr/sbin/nologin grasp
WORKDIR /app
