"""``grasp status``: each service alive (answers health), hung (token, no answer) or absent."""

from __future__ import annotations

import argparse

import zenoh

from grasp_bus import keys
from grasp_ops.health import State, overall, probe_service


def cmd_status(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Each service alive (answers health), hung (token, no answer) or absent (no token)."""
    need = [n for n in args.need.split(",") if n] if args.need else list(keys.NEEDED)
    unknown = sorted(set(need) - set(keys.SERVICES) - {"router"})
    if unknown:
        raise UsageError(f"--need: unknown services {', '.join(unknown)}")
    out = service_states(session, min(args.timeout, args.health_timeout))
    bad = [f"grasp-{s} is {out[s]['state']}" for s in need if out[s]["state"] != "alive"]
    out["ok"] = not bad
    if bad:
        raise StatusFailed(out, "; ".join(bad))
    return out


def service_states(session: zenoh.Session, wait: float = 1.0) -> dict:
    """Each service's state (alive, hung, absent; the router maybe reachable) and instances.

    From liveliness and each instance's health query: ``grasp status`` and the console.
    """
    out: dict = {}
    for svc in ("router", *[s for s in keys.SERVICES if s != "operator"]):
        rows = probe_service(session, svc, wait)
        state = overall(rows)
        out[svc] = {
            "state": str(state),
            "alive": state == State.ALIVE,
            "instances": [r.as_dict() for r in rows],
        }
    if out["router"]["state"] == "absent":  # zenohd answers no health: reachable is all we know
        out["router"]["state"] = "reachable"
    return out


class StatusFailed(Exception):
    """A needed service is not healthy (exit code 1, with the whole table)."""

    def __init__(self, result: dict, message: str) -> None:
        super().__init__(message)
        self.result = result


class UsageError(Exception):
    """A flag value the parser could not check (exit code 2)."""


def print_status(result: dict) -> None:
    """The status table as text, a service a line."""
    for svc, v in result.items():
        if not isinstance(v, dict):
            continue
        rows = ", ".join(
            f"{r['id']} {r['state']}" + (f" (pid {r['pid']})" if "pid" in r else "")
            for r in v["instances"]
        )
        print(f"{svc:<9} {v['state']:<9} {rows}")
