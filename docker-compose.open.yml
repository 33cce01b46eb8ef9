# The OPEN bus, only when asked for by name (development on your own machine):
#   docker compose -f docker-compose.yml -f docker-compose.open.yml up -d
#   docker compose -f docker-compose.yml -f docker-compose.open.yml run --rm grasp-operator status
# No TLS, no authentication, no access control: anyone who reaches the router can take the
# detector's queries or move the arm. The router stays on the host's loopback unless
# GRASP_ROUTER_BIND says otherwise. grasp-certs makes nothing and prints this warning.
# (With docker-compose.local.yml, name this file after it, so its router command wins.)
version: "3.9"

x-open: &open
  GRASP_ZENOH_CONNECT: tcp/zenoh:7447
  GRASP_SECURE_DIR: ""

services:
  grasp-certs:
    command: ["--open"]

  zenoh:
    # flags both zenohd and the project's router (docker-compose.local.yml) take
    command: ["--cfg", "scouting/multicast/enabled:false", "-l", "tcp/0.0.0.0:7447"]
    environment:
      GRASP_ZENOH_CONNECT: tcp/localhost:7447
      GRASP_SECURE_DIR: ""

  grasp-sim:
    environment: *open

  grasp-detector:
    environment: *open

  grasp-detector-classic:
    environment: *open

  grasp-angle:
    environment: *open

  grasp-planner:
    environment: *open

  grasp-operator:
    environment: *open
