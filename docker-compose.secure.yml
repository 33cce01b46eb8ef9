# Secure mode for docker-compose.yml: the router speaks TLS only (plain TCP is not listened
# on), with mutual certificates, a password per identity and default-deny access control
# (docs/access_control.json5 explains the rules). Make the files first, then:
#   grasp certs --out ./certs            # or GRASP_CERTS=/path/to/dir
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml run --rm grasp-operator status
# Each container mounts the directory read-only and logs in as its own identity; the keys
# are 0600, so they must belong to the uid the images run as.
version: "3.9"

x-secure: &secure
  GRASP_ZENOH_CONNECT: tls/zenoh:7447
  GRASP_SECURE_DIR: /certs

services:
  zenoh:
    command: ["-c", "/certs/zenohd.json5"]
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]
    environment:  # for images with a HEALTHCHECK (the project's router); zenohd ignores them
      GRASP_ZENOH_CONNECT: tls/localhost:7447
      GRASP_SECURE_DIR: /certs

  grasp-sim:
    environment:
      <<: *secure
      MUJOCO_GL: egl
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]

  grasp-detector:
    environment: *secure
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]

  grasp-detector-classic:
    environment: *secure
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]

  grasp-angle:
    environment: *secure
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]

  grasp-planner:
    environment: *secure
    volumes: ["${GRASP_CERTS:-./certs}:/certs:ro"]

  grasp-operator:
    environment: *secure
    volumes: ["./out:/work/out", "${GRASP_CERTS:-./certs}:/certs:ro"]
