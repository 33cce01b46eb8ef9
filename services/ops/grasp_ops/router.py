"""A Zenoh router for the local stack: a zenoh session in router mode (docker uses zenohd).

It also answers ``grasp/router/v3/health`` and holds a liveliness token, so the supervisor
and ``grasp status`` can tell a frozen router from a live one, and it drops oversized
messages per key (grasp_bus.limits) before any service sees them.

SIGHUP reloads: the router builds its config again from the flags (in secure mode that re-reads
the certificates, ``usrpwd.txt`` and ``access_control.json5``), closes its session and opens
a new one on the same endpoints. Every link drops for a moment; clients reconnect with their
own credentials, and one whose password or identity ``grasp certs`` rotated or revoked is
refused. A config that fails to build is logged and the old session keeps serving.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable

import zenoh

from grasp_bus import limits
from grasp_runtime import security
from grasp_runtime.config import ENV_CONFIG, add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import STOP_WITHIN, Service

log = logging.getLogger("grasp-router")


def _close(session: zenoh.Session, svc: Service, seconds: float) -> bool:
    """Close the service, then the session, within ``seconds``; whether both finished."""
    done = threading.Event()

    def run() -> None:
        svc.close()
        session.close()
        done.set()

    threading.Thread(target=run, daemon=True).start()
    return done.wait(seconds)


def _open(build: Callable[[], zenoh.Config]) -> tuple[zenoh.Session, Service]:
    """Open the router's session, retrying briefly while the old one's port is released."""
    conf = build()
    for attempt in range(20):
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError:
            if attempt == 19:
                raise
            time.sleep(0.1)
            conf = build()  # a zenoh.Config is consumed by open
    return session, Service(session, "router", {})


def serve(build: Callable[[], zenoh.Config], banner: str) -> int:
    """Serve until SIGINT/SIGTERM; on SIGHUP, reopen with ``build()``'s fresh config."""
    stop, hup, wake = threading.Event(), threading.Event(), threading.Event()
    for sig, ev in ((signal.SIGTERM, stop), (signal.SIGINT, stop), (signal.SIGHUP, hup)):
        signal.signal(sig, lambda *_, ev=ev: (ev.set(), wake.set()))
    session, svc = _open(build)
    log.info("grasp-router up (%s)", banner)
    while True:
        # a timed wait: a signal that lands on one of zenoh's threads does not interrupt an
        # untimed one, and Python runs the handler only when the main thread wakes
        while not wake.wait(0.2):
            pass
        wake.clear()
        if stop.is_set():
            break
        hup.clear()
        try:
            build()  # a bad config (a missing file) is found before the old session goes
        except (SystemExit, ValueError, OSError) as err:
            log.error("reload refused, still serving the old config: %s", err)
            continue
        log.info("SIGHUP: reloading the config")
        _close(session, svc, STOP_WITHIN)
        session, svc = _open(build)
        log.info("grasp-router reloaded (%s)", banner)
    clean = _close(session, svc, STOP_WITHIN * 0.9)
    log.info("grasp-router stopped%s", "" if clean else " (a close did not finish in time)")
    if not clean:
        for h in logging.getLogger().handlers:
            h.flush()
        os._exit(0)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run a router until SIGINT or SIGTERM (SIGHUP reloads its config)."""
    parser = argparse.ArgumentParser(prog="grasp-router", description=__doc__.split("\n\n")[0])
    add_zenoh_args(parser)
    args = parser.parse_args(argv)
    setup_logging()
    args.mode = "router"
    secure = security.secure_dir(args.secure)
    config_file = args.config or os.environ.get(ENV_CONFIG)
    if not args.listen and not config_file:  # a config file says where it listens
        args.listen = ["tls/localhost:7447" if secure else "tcp/127.0.0.1:7447"]

    def build() -> zenoh.Config:
        conf = config_from_args(args, "router")
        conf.insert_json5("low_pass_filter", json.dumps(limits.router_filters()))
        return conf

    if secure:
        mode = f"secure: TLS + mTLS, user/password, access control from {secure}"
    elif config_file:
        mode = f"transport, authentication and access control as {config_file} says"
    else:
        mode = "OPEN bus: no TLS, no authentication, no access control (development only)"
    where = ", ".join(args.listen or ["the config file's endpoints"])
    return serve(build, f"listening on {where}; {mode}")


if __name__ == "__main__":
    raise SystemExit(main())
