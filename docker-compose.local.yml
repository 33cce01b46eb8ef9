# Only what a machine without Docker Hub cannot have (scripts/test-compose.sh uses it):
# the router image, built locally from the project's own router (docker/router.Dockerfile)
# instead of eclipse/zenoh, and the build arguments that point the Dockerfiles at a local
# Debian base image and package index. Everything else is docker-compose.yml as users run it.
version: "3.9"

x-local-build: &local-build
  BASE_IMAGE: zgrasp/base:0.1.0

services:
  zenoh:
    image: zgrasp/router:0.1.0
    build: {context: ., dockerfile: docker/router.Dockerfile, args: *local-build}
    command: ["-l", "tcp/0.0.0.0:7447"]
