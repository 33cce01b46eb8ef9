"""One way to build every service's Zenoh config: the same flags and environment variables.

Flags follow zenoh-python's examples (-m, -e, -l, -c, --cfg). Defaults suit zgrasp: client
mode, multicast scouting off, connect to GRASP_ZENOH_CONNECT (tcp/127.0.0.1:7447), and keep
retrying the router so a service may start before it (compose starts them in parallel).

Two defaults are about failure: a 3 s link lease (zenoh's is 10 s), so a frozen or cut-off
process is dropped, its token withdrawn and its pending queries ended within about 3 s; and
an rx ``max_message_size`` per process from grasp_bus.limits, so an oversized message is
refused before it is assembled in memory (shared memory off: on one host it would carry
payloads past that limit). A link whose queue stays full of blocking messages (queries,
declarations) for 1 s is closed (zenoh: 5 s): a cut-off peer must never stall the router
for everyone else for long.
"""

from __future__ import annotations

import argparse
import json
import os

import zenoh

from grasp_bus import limits
from grasp_runtime import security

LEASE_MS = 3000
KEEP_ALIVE = 4  # keep-alives per lease
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENV_CONNECT = "GRASP_ZENOH_CONNECT"
ENV_LISTEN = "GRASP_ZENOH_LISTEN"
ENV_MODE = "GRASP_ZENOH_MODE"
ENV_CONFIG = "GRASP_ZENOH_CONFIG"
ENV_IDENTITY = "GRASP_IDENTITY"


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the common Zenoh flags to a service's argument parser."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "-m",
        "--mode",
        choices=["client", "peer", "router"],
        default=None,
        help=f"session mode (default client, env {ENV_MODE})",
    )
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to (repeatable; env {ENV_CONNECT}, default {DEFAULT_ENDPOINT})",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; env {ENV_LISTEN})",
    )
    g.add_argument(
        "-c",
        "--config",
        default=None,
        metavar="FILE",
        help=f"zenoh JSON5 config file (env {ENV_CONFIG})",
    )
    g.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="set one config key to a JSON5 value, e.g. --cfg 'transport/link/tx/lease:3000'",
    )
    g.add_argument(
        "--connect-timeout",
        type=float,
        default=None,
        metavar="S",
        help="give up connecting to the router after S seconds (default: retry forever)",
    )
    g.add_argument(
        "--secure",
        default=None,
        metavar="DIR",
        help="secure mode: TLS, mTLS, user/password and the router's access control, with the "
        f"files `grasp certs --out DIR` made (env {security.ENV_SECURE})",
    )
    g.add_argument(
        "--identity",
        default=None,
        metavar="NAME",
        help=f"secure-mode identity (default: this process's role; env {ENV_IDENTITY})",
    )
    return parser


def _split_env(name: str) -> list[str] | None:
    value = os.environ.get(name, "").strip()
    return [v.strip() for v in value.split(",") if v.strip()] or None


def make_config(
    mode: str | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | None = None,
    cfg: list[str] | None = None,
    connect_timeout: float | None = None,
    process: str = "operator",
    secure: str | os.PathLike | None = None,
    identity: str | None = None,
) -> zenoh.Config:
    """Build a zenoh.Config; explicit arguments beat environment variables beat defaults.

    ``process`` names the service (sim, detector, angle, planner, operator, router); it sets
    the largest message this session accepts (grasp_bus.limits.PROCESS) and, in secure mode
    (``secure`` or GRASP_SECURE_DIR), the identity it logs in as unless ``identity`` is given.
    """
    config_file = config_file or os.environ.get(ENV_CONFIG)
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    mode = mode or os.environ.get(ENV_MODE) or "client"
    conf.insert_json5("mode", json.dumps(mode))
    connect = connect or _split_env(ENV_CONNECT)
    listen = listen or _split_env(ENV_LISTEN)
    sdir = security.secure_dir(str(secure) if secure else None)
    if connect is None and mode == "client":
        connect = [security.DEFAULT_SECURE_ENDPOINT if sdir else DEFAULT_ENDPOINT]
    if sdir:
        for ep in (connect or []) + (listen or []):
            if not ep.startswith("tls/"):
                raise ValueError(
                    f"secure mode ({sdir}) speaks TLS only: endpoint {ep!r} must be tls/HOST:PORT"
                )
        ident = identity or os.environ.get(ENV_IDENTITY) or process
        security.apply(conf, security.Credentials(sdir, ident), router=mode == "router")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    conf.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    conf.insert_json5("transport/link/rx/max_message_size", str(limits.process_limit(process)))
    # a link whose queue stays full of blocking messages (declarations) for 1 s is closed,
    # instead of stalling the router's routing for every other link for 5 s
    conf.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close", "1000000"
    )
    # shared memory would carry same-host payloads up to its pool size past max_message_size
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if mode == "client":
        timeout_ms = -1 if connect_timeout is None else int(connect_timeout * 1000)
        conf.insert_json5("connect/timeout_ms", json.dumps({"client": timeout_ms}))
        conf.insert_json5("connect/exit_on_failure", json.dumps({"client": True}))
        conf.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}),
        )
    for item in cfg or []:
        k, sep, v = item.partition(":")
        if not sep:
            raise ValueError(f"--cfg expects KEY:VALUE, got {item!r}")
        conf.insert_json5(k, v)
    return conf


def config_from_args(args: argparse.Namespace, process: str = "operator") -> zenoh.Config:
    """Build the config from flags added by add_zenoh_args; a bad setting exits with its reason."""
    try:
        return make_config(
            process=process,
            mode=args.mode,
            connect=args.connect,
            listen=args.listen,
            config_file=args.config,
            cfg=args.cfg,
            connect_timeout=args.connect_timeout,
            secure=args.secure,
            identity=args.identity,
        )
    except (ValueError, OSError) as err:
        raise SystemExit(f"grasp-{process}: {err}") from None
