"""A Zenoh router for the local stack: a zenoh session in router mode (docker uses zenohd).

It also answers ``grasp/router/v3/health`` and holds a liveliness token, so the supervisor
and ``grasp status`` can tell a frozen router from a live one, and it drops oversized
messages per key (grasp_bus.limits) before any service sees them.
"""

from __future__ import annotations

import argparse
import json
import logging
import os

from grasp_bus import limits
from grasp_runtime import security
from grasp_runtime.config import ENV_CONFIG, add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import Service, serve_until_signal

log = logging.getLogger("grasp-router")


def main(argv: list[str] | None = None) -> int:
    """Run a router until SIGINT or SIGTERM."""
    parser = argparse.ArgumentParser(prog="grasp-router", description=__doc__.split("\n\n")[0])
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    setup_logging()
    args.mode = "router"
    secure = security.secure_dir(args.secure)
    config_file = args.config or os.environ.get(ENV_CONFIG)
    if not args.listen and not config_file:  # a config file says where it listens
        args.listen = ["tls/localhost:7447" if secure else "tcp/127.0.0.1:7447"]
    conf = config_from_args(args, "router")
    conf.insert_json5("low_pass_filter", json.dumps(limits.router_filters()))
    if secure:
        mode = f"secure: TLS + mTLS, user/password, access control from {secure}"
    elif config_file:
        mode = f"transport, authentication and access control as {config_file} says"
    else:
        mode = "OPEN bus: no TLS, no authentication, no access control (development only)"
    return serve_until_signal(
        conf,
        lambda session: Service(session, "router", {}),
        "grasp-router",
        "listening on " + ", ".join(args.listen or ["the config file's endpoints"]) + f"; {mode}",
    )


if __name__ == "__main__":
    raise SystemExit(main())
