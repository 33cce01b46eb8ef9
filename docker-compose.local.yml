# Only what a machine without Docker Hub cannot have (scripts/test-compose.sh uses it):
# the router image, built locally from the project's own router (docker/router.Dockerfile)
# instead of eclipse/zenoh, and the build arguments that point the Dockerfiles at a local
# Debian base image and package index. Everything else is docker-compose.yml as users run it:
# secure by default (the project's router takes --secure DIR: the router identity's volume,
# with the CA, its certificate, key, password, the password dictionary and access control).
# With the open override, name it last: -f docker-compose.local.yml -f docker-compose.open.yml
version: "3.9"

x-local-build: &local-build
  BASE_IMAGE: zgrasp/base:0.1.0

services:
  zenoh:
    image: zgrasp/router:0.1.0
    build: {context: ., dockerfile: docker/router.Dockerfile, args: *local-build}
    command: ["--secure", "/certs", "-l", "tls/0.0.0.0:7447"]
