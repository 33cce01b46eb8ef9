"""The audit a service keeps of the requests that change the world (who moved the arm).

The sim audits execute, gripper, stop and reset, the angle service every reload: each entry
says what was asked, who the request says sent it, which session sent it and how it ended.
Entries go to the log, to a bounded ring (the ``audit`` query answers the last ones) and onto
``grasp/<service>/v3/audit`` as they are written, so ``grasp record`` keeps them.

What is proven and what is claimed (docs/architecture.md, "Audit"): on an open bus every
field is the caller's word. In secure mode the router lets only certain certificate identities
send each query (grasp_runtime.security.ROLES); ``acl`` names them, and that part is enforced.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from collections.abc import Callable

import msgspec
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import MAX_AUDIT, AuditEntry, AuditReply, AuditRequest
from grasp_runtime import publish, security
from grasp_runtime.server import caller_session

log = logging.getLogger(__name__)

Describe = Callable[[msgspec.Struct], tuple[str, list[str]]]  # request -> (detail, caller)


def allowed_callers(service: str, resource: str) -> list[str]:
    """The identities whose role may send this query in secure mode (security.ROLES)."""
    wanted = set(security.res(service, resource))
    return [name for name, role in security.ROLES.items() if wanted & set(role.call)]


class AuditLog:
    """A service's audit: a ring of the last MAX_AUDIT entries, each also logged and published."""

    def __init__(self, session: zenoh.Session, service: str, instance: str) -> None:
        self.service, self.instance = service, instance
        self._ring: deque[AuditEntry] = deque(maxlen=MAX_AUDIT)
        self._lock = threading.Lock()
        self._written = 0
        self._pub = session.declare_publisher(
            keys.key(service, "audit"), congestion_control=zenoh.CongestionControl.BLOCK
        )

    def write(self, entry: AuditEntry) -> None:
        """Keep, log and publish one entry (a lost put is logged; the ring still has it)."""
        with self._lock:
            self._ring.append(entry)
            self._written += 1
        log.info(
            "audit: %s %s by %s (session %s): %s",
            entry.action,
            entry.detail,
            ", ".join(entry.caller) or "an unnamed caller",
            entry.session or "unknown",
            entry.outcome,
        )
        try:
            publish.put(self._pub, entry)
        except zenoh.ZError as err:
            log.warning("audit entry not published: %s", err)

    def audited(self, action: str, fn: Callable, describe: Describe) -> Callable:
        """``fn`` (a handler) with an entry written when it ends, however it ends."""

        @functools.wraps(fn)
        def run(req: msgspec.Struct) -> msgspec.Struct:
            stamp, t0 = time.time(), time.monotonic()
            detail, caller = describe(req)
            session = caller_session()
            outcome = "ok"
            try:
                return fn(req)
            except BusError as err:
                outcome = f"{err.code}: {err.message}"
                raise
            except Exception as err:
                outcome = f"internal: {type(err).__name__}: {err}"
                raise
            finally:
                self.write(
                    AuditEntry(
                        stamp=stamp,
                        service=self.service,
                        instance=self.instance,
                        action=action,
                        detail=detail,
                        caller=caller,
                        session=session,
                        acl=allowed_callers(self.service, action)
                        if security.active_identity
                        else [],
                        outcome=outcome,
                        duration_s=round(time.monotonic() - t0, 4),
                    )
                )

        return run

    def on_query(self, req: AuditRequest) -> AuditReply:
        """The kept entries since ``req.since``, the newest ``req.limit`` of them, oldest first."""
        with self._lock:
            rows = [e for e in self._ring if e.stamp >= req.since]
            dropped = self._written - len(self._ring)
        return AuditReply(
            service=self.service,
            instance=self.instance,
            entries=rows[-req.limit :],
            dropped=dropped,
        )

    def close(self) -> None:
        """Stop publishing."""
        self._pub.undeclare()
