"""``grasp audit``: who moved the arm, reset or stopped it, and who reloaded the angle model.

Asks every live instance of each audited service (keys.AUDITED: the sim and the angle
service) for its kept entries (grasp_runtime.audit) and lists them oldest first. ``--since``
takes seconds ago (``300``) or an ISO time (``2026-12-18T22:00:00``, UTC unless it says).
An instance that does not answer is named in the result, not skipped in silence.
"""

from __future__ import annotations

import argparse
import datetime as dt
import getpass
import socket
import time

import msgspec
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import MAX_CALLER, AuditReply, AuditRequest
from grasp_operator.status import UsageError
from grasp_runtime import security
from grasp_runtime.client import alive_instances, call


def who(command: str) -> str:
    """The ``caller`` this CLI writes into the requests it audits (the operator's own word)."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "?"
    ident = security.active_identity or "open bus"
    return f"grasp {command} ({user}@{socket.gethostname()}, {ident})"[:MAX_CALLER]


def parse_since(text: str | None, now: float | None = None) -> float:
    """``--since``: seconds ago or an ISO time, as a time.time() value (None: everything)."""
    if text is None:
        return 0.0
    now = time.time() if now is None else now
    try:
        seconds = float(text)
    except ValueError:
        try:
            when = dt.datetime.fromisoformat(text)
        except ValueError:
            raise UsageError(
                f"--since {text!r}: give seconds ago (300) or an ISO time (2026-12-18T22:00:00)"
            ) from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.UTC)
        return when.timestamp()
    if not seconds >= 0:
        raise UsageError(f"--since {text!r}: seconds ago must be 0 or more")
    return now - seconds


def audit(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Every audited service's entries since ``args.since``, merged, oldest first."""
    req = AuditRequest(since=parse_since(args.since))
    entries: list[dict] = []
    instances: dict[str, list[str]] = {}
    unanswered: list[str] = []
    for service in keys.AUDITED:
        instances[service] = []
        for token in alive_instances(session, service):
            inst = keys.instance_of(token)
            key = keys.instance_key(service, inst, "audit")
            try:
                rep = call(session, key, req, AuditReply, timeout=args.timeout)
            except BusError as err:
                unanswered.append(f"{service} {inst}: {err.message}")
                continue
            instances[service].append(inst)
            entries += [msgspec.to_builtins(e) for e in rep.entries]
    entries.sort(key=lambda e: e["stamp"])
    return {"entries": entries, "instances": instances, "unanswered": unanswered}


def _when(stamp: float) -> str:
    return dt.datetime.fromtimestamp(stamp, dt.UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def show(result: dict) -> None:
    """One line per entry: when, where, what, who, how it ended."""
    for e in result["entries"]:
        caller = ", ".join(e["caller"]) or "an unnamed caller"
        acl = f" [acl: {' or '.join(e['acl'])}]" if e["acl"] else ""
        print(
            f"{_when(e['stamp'])} {e['service']}/{e['instance']} {e['action']} {e['detail']}"
            f" by {caller} (session {e['session'] or 'unknown'}){acl}: {e['outcome']}"
        )
    asked = ", ".join(f"{n} {s}" for s, insts in result["instances"].items() if (n := len(insts)))
    print(f"{len(result['entries'])} entries from {asked or 'no instance'}")
    for line in result["unanswered"]:
        print(f"no answer: {line}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``audit`` subcommand's flags."""
    a = sub.add_parser("audit", help="who moved, reset or stopped the arm, and who reloaded")
    a.add_argument(
        "--since", default=None, help="seconds ago (300) or an ISO time; default: all kept"
    )
