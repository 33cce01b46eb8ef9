"""A Zenoh router for the local stack: a zenoh session in router mode (docker uses zenohd)."""

from __future__ import annotations

import argparse
import logging
import signal
import threading

import zenoh

from grasp_bus.config import add_zenoh_args, config_from_args
from grasp_bus.logs import setup_logging

log = logging.getLogger("grasp-router")


def main(argv: list[str] | None = None) -> int:
    """Run a router until SIGINT or SIGTERM."""
    parser = argparse.ArgumentParser(prog="grasp-router", description=__doc__)
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    setup_logging()
    args.mode = "router"
    if not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]
    conf = config_from_args(args)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with zenoh.open(conf) as session:
        log.info("router %s listening on %s", session.zid(), ", ".join(args.listen))
        stop.wait()
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
