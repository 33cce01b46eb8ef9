"""``python -m grasp_ops.healthcheck [SERVICE]``: the container HEALTHCHECK of a zgrasp image.

Healthy means this container's own instance answers its ``health`` query within 5 s: the
instance id is the one the service wrote to ``$GRASP_INSTANCE_FILE`` when it started (so a
replica's health is its own, not a sibling's). Exit 0 healthy, 1 not, with the reason.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import zenoh

from grasp_bus.errors import BusError
from grasp_ops.health import State, probe
from grasp_runtime.config import make_config
from grasp_runtime.server import INSTANCE_FILE_ENV


def main(argv: list[str] | None = None) -> int:
    """Ask this container's service instance for its health."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_ops.healthcheck", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("service", nargs="?", help="the service this container runs (checked)")
    want = p.parse_args(sys.argv[1:] if argv is None else argv).service
    path = os.environ.get(INSTANCE_FILE_ENV, "/tmp/grasp-instance")
    try:
        name, instance = Path(path).read_text().split()
    except (OSError, ValueError):
        print(f"unhealthy: no instance file {path} yet (still starting?)", file=sys.stderr)
        return 1
    if want and want != name:
        print(f"unhealthy: {path} names {name}, not {want}", file=sys.stderr)
        return 1
    try:
        with zenoh.open(make_config(connect_timeout=3, process=name)) as s:
            h = probe(s, name, instance, 5.0)
    except (BusError, zenoh.ZError, ValueError, OSError) as err:
        print(f"unhealthy: grasp-{name} {instance}: {err}", file=sys.stderr)
        return 1
    if h.state != State.ALIVE:
        print(f"unhealthy: grasp-{name} {instance} is {h.state}: {h.error}", file=sys.stderr)
        return 1
    print(f"healthy: grasp-{name} {instance} ({h.uptime_s:.0f} s up)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
