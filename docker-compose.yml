# zgrasp in containers: the official Zenoh router and one container per service.
# This file is the one place that wires services together; every service connects to the
# router by name with multicast scouting off (it does not work on Docker networks).
#   docker compose up                                  # router + services
#   docker compose run --rm grasp-operator status      # the CLI against the running stack
#   docker compose run --rm grasp-operator snapshot /work/out/frame.png
# This default is an OPEN bus (no TLS, no authentication, no access control), published on
# the host's loopback only (GRASP_ROUTER_BIND=0.0.0.0 to publish it wider, at your risk).
# Deploy with the secure override instead (TLS + mTLS, passwords, default-deny access control):
#   grasp certs --out ./certs
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
version: "3.9"

x-service: &service
  restart: unless-stopped
  depends_on: [zenoh]
  environment:
    GRASP_ZENOH_CONNECT: tcp/zenoh:7447
    GRASP_LOG_LEVEL: INFO

services:
  grasp-base:
    # the shared heavy layer (torch, mujoco, zenoh, ...): build it first,
    #   docker compose build grasp-base && docker compose build
    build: {context: ., dockerfile: docker/base.Dockerfile}
    image: zgrasp/base:0.1.0
    profiles: ["build"]

  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["--no-multicast-scouting", "-l", "tcp/0.0.0.0:7447"]
    ports: ["${GRASP_ROUTER_BIND:-127.0.0.1}:7447:7447"]
    restart: unless-stopped

  grasp-sim:
    <<: *service
    build: {context: ., dockerfile: services/sim/Dockerfile}
    image: zgrasp/grasp-sim:0.1.0
    environment:
      GRASP_ZENOH_CONNECT: tcp/zenoh:7447
      MUJOCO_GL: egl
    command: ["--rate", "15", "--pace", "realtime"]

  grasp-detector:
    <<: *service
    build: {context: ., dockerfile: services/detector/Dockerfile}
    image: zgrasp/grasp-detector:0.1.0
    # Faster R-CNN with the shipped weights, detect queries (add "--stream" for detections on
    # every sim frame; queries still go first)
    command: ["--model", "faster-rcnn", "--threads", "1"]

  grasp-detector-classic:
    # the classic OpenCV detector, same contract: start it in place of grasp-detector
    #   docker compose stop grasp-detector && docker compose --profile classic up -d grasp-detector-classic
    <<: *service
    build: {context: ., dockerfile: services/detector/Dockerfile}
    image: zgrasp/grasp-detector:0.1.0
    profiles: ["classic"]
    command: ["--model", "classic"]

  grasp-angle:
    <<: *service
    build: {context: ., dockerfile: services/angle/Dockerfile}
    image: zgrasp/grasp-angle:0.1.0
    # shipped weights by default; mount a folder and pass --weights-rgb/--weights-binary (or
    # query grasp/angle/v3/reload) to serve others
    command: []

  grasp-planner:
    <<: *service
    build: {context: ., dockerfile: services/planner/Dockerfile}
    image: zgrasp/grasp-planner:0.1.0
    command: []

  grasp-operator:
    build: {context: ., dockerfile: services/operator/Dockerfile}
    image: zgrasp/grasp-operator:0.1.0
    profiles: ["cli"]
    depends_on: [zenoh]
    environment:
      GRASP_ZENOH_CONNECT: tcp/zenoh:7447
    volumes: ["./out:/work/out"]
