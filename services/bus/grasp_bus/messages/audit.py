"""The audit: who asked the sim to move the arm (or reset, stop) and the angle service to reload.

Each service keeps its last entries in a bounded ring (the ``audit`` query returns them) and
publishes each one as it is written on ``grasp/<service>/v3/audit`` (so recordings keep them).
How much of ``caller`` and ``session`` a caller can make up is in docs/architecture.md, "Audit".
"""

from __future__ import annotations

import math

import msgspec

from grasp_bus.messages.core import Message, _bad

MAX_CALLER = 200  # characters of a request's self-declared ``caller``
MAX_AUDIT = 1000  # entries an audit query may ask for (and each service keeps)


def check_caller(caller: str) -> None:
    """A request's ``caller`` is a short, printable name (it is written to the audit)."""
    if len(caller) > MAX_CALLER or not caller.isprintable():
        raise _bad(f"caller must be at most {MAX_CALLER} printable characters")


class AuditEntry(Message, kw_only=True, forbid_unknown_fields=True):
    """One audited request: what it asked, who says they sent it, and how it ended."""

    stamp: float  # time.time() when the request arrived
    service: str  # sim or angle
    instance: str
    action: str  # execute, gripper, stop, reset, reload
    detail: str  # what it asked (points and duration, command, seed, the checkpoint's sha256)
    caller: list[str]  # motions: their owners' liveliness keys; else the request's ``caller``
    session: str = ""  # the calling session's zenoh id, as the query's source_info gives it
    acl: list[str] = msgspec.field(default_factory=list)  # secure mode: identities allowed
    outcome: str = "ok"  # "ok", or "<error code>: <message>"
    duration_s: float = 0.0


class AuditRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """The entries since a wall-clock time (0: all kept), at most ``limit``, newest last."""

    since: float = 0.0
    limit: int = MAX_AUDIT

    def validate(self) -> None:
        if not math.isfinite(self.since):
            raise _bad("since must be a finite time.time() value")
        if not 1 <= self.limit <= MAX_AUDIT:
            raise _bad(f"limit must be in 1..{MAX_AUDIT}, got {self.limit}")


class AuditReply(Message, kw_only=True, forbid_unknown_fields=True):
    """One instance's audit entries, oldest first, and how many it has dropped from its ring."""

    service: str
    instance: str
    entries: list[AuditEntry]
    dropped: int = 0
