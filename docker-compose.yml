# zgrasp in containers: the official Zenoh router and one container per service.
# This file is the one place that wires services together; every service connects to the
# router by name with multicast scouting off (it does not work on Docker networks).
#   docker compose up -d                               # certificates, router + services
#   docker compose run --rm grasp-operator status      # the CLI, as the operator identity
#   docker compose run --rm grasp-operator snapshot /work/out/frame.png
# SECURE BY DEFAULT: the one-shot grasp-certs service makes a CA and a certificate, key and
# password per identity on first start (kept in volumes and reused on every later start);
# the router speaks TLS only, with mutual certificates, passwords and default-deny access
# control (docs/access_control.json5). Least privilege: each container mounts only its own
# identity's volume (certs-<identity>, read-only at /certs: the CA and its own certificate,
# key and password), so the detector's container cannot read the planner's key.
# The router is published on the host's loopback only (GRASP_ROUTER_BIND=0.0.0.0 to widen).
# An OPEN bus (no TLS, no authentication, no access control) only when asked for by name:
#   docker compose -f docker-compose.yml -f docker-compose.open.yml up -d
version: "3.9"

x-after-certs: &after-certs
  zenoh: {condition: service_started}
  grasp-certs: {condition: service_completed_successfully}

x-secure: &secure
  GRASP_ZENOH_CONNECT: tls/zenoh:7447
  GRASP_SECURE_DIR: /certs

x-service: &service
  restart: unless-stopped
  depends_on: *after-certs
  environment: &service-env
    <<: *secure
    GRASP_LOG_LEVEL: INFO

services:
  grasp-base:
    # the shared heavy layer (torch, mujoco, zenoh, ...): build it first,
    #   docker compose build grasp-base && docker compose build
    build: {context: ., dockerfile: docker/base.Dockerfile}
    image: zgrasp/base:0.1.0
    profiles: ["build"]

  grasp-certs:
    # one-shot init (grasp_operator.certs_init, in the operator image, as root): makes the
    # set into its own volume on first start, keeps it later, and gives each identity's
    # volume only that identity's files (0400, owned by the images' user 10001)
    build: {context: ., dockerfile: services/operator/Dockerfile}
    image: zgrasp/grasp-operator:0.1.0
    user: "0"
    entrypoint: ["python", "-m", "grasp_operator.certs_init"]
    command: ["--master", "/certs", "--volumes", "/identities"]
    restart: "no"
    volumes:
      - certs:/certs
      - certs-router:/identities/router
      - certs-sim:/identities/sim
      - certs-detector:/identities/detector
      - certs-angle:/identities/angle
      - certs-planner:/identities/planner
      - certs-operator:/identities/operator

  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/certs/zenohd.json5"]  # written by grasp-certs: TLS, mTLS, ACL, sizes
    ports: ["${GRASP_ROUTER_BIND:-127.0.0.1}:7447:7447"]
    restart: unless-stopped
    depends_on: {grasp-certs: {condition: service_completed_successfully}}
    volumes: ["certs-router:/certs:ro"]
    environment:  # for images with a HEALTHCHECK (the project's router); zenohd ignores them
      GRASP_ZENOH_CONNECT: tls/localhost:7447
      GRASP_SECURE_DIR: /certs

  grasp-sim:
    <<: *service
    build: {context: ., dockerfile: services/sim/Dockerfile}
    image: zgrasp/grasp-sim:0.1.0
    environment:
      <<: *service-env
      MUJOCO_GL: egl
    volumes: ["certs-sim:/certs:ro"]
    command: ["--rate", "15", "--pace", "realtime"]

  grasp-detector:
    <<: *service
    build: {context: ., dockerfile: services/detector/Dockerfile}
    image: zgrasp/grasp-detector:0.1.0
    volumes: ["certs-detector:/certs:ro"]
    # Faster R-CNN with the shipped weights, detect queries (add "--stream" for detections on
    # every sim frame; queries still go first)
    command: ["--model", "faster-rcnn", "--threads", "1"]

  grasp-detector-classic:
    # the classic OpenCV detector, same contract and identity: start it in place of grasp-detector
    #   docker compose stop grasp-detector && docker compose --profile classic up -d grasp-detector-classic
    <<: *service
    build: {context: ., dockerfile: services/detector/Dockerfile}
    image: zgrasp/grasp-detector:0.1.0
    profiles: ["classic"]
    volumes: ["certs-detector:/certs:ro"]
    command: ["--model", "classic"]

  grasp-angle:
    <<: *service
    build: {context: ., dockerfile: services/angle/Dockerfile}
    image: zgrasp/grasp-angle:0.1.0
    volumes: ["certs-angle:/certs:ro"]
    # shipped weights by default; pass --weights-rgb/--weights-binary (or query
    # grasp/angle/v3/reload, with the checkpoint's bytes) to serve others
    command: []

  grasp-planner:
    <<: *service
    build: {context: ., dockerfile: services/planner/Dockerfile}
    image: zgrasp/grasp-planner:0.1.0
    volumes: ["certs-planner:/certs:ro"]
    command: []

  grasp-operator:
    build: {context: ., dockerfile: services/operator/Dockerfile}
    image: zgrasp/grasp-operator:0.1.0
    profiles: ["cli"]
    depends_on: *after-certs
    environment: *secure
    volumes: ["./out:/work/out", "certs-operator:/certs:ro"]

volumes:
  certs:  # the whole set: mounted by grasp-certs only
  certs-router:
  certs-sim:
  certs-detector:
  certs-angle:
  certs-planner:
  certs-operator:
