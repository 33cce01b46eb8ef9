# grasp-detector: Faster R-CNN on CPU (torch CPU wheels) or the classic OpenCV detector
# (--model classic; it needs no torch, but one image serves both). No MuJoCo in this image.
# Build from the repository root: docker build -f services/detector/Dockerfile .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*
ENV PYTHONUNBUFFERED=1 GRASP_ZENOH_CONNECT=tcp/zenoh:7447
WORKDIR /app
COPY requirements.txt ./
RUN grep -E '^(torch|torchvision)==' requirements.txt > req-torch.txt \
 && pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu -r req-torch.txt
COPY services/bus /app/services/bus
COPY services/robotics /app/services/robotics
COPY services/detector /app/services/detector
# each package with the dependencies its own pyproject declares, pinned by requirements.txt
RUN pip install --no-cache-dir -c requirements.txt /app/services/bus /app/services/robotics /app/services/detector
ENTRYPOINT ["grasp-detector"]
