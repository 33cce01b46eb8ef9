"""The one health probe: is an instance alive (answers ``health``), hung or absent.

grasp-stack's supervisor, ``grasp status``, the fault bench and the container HEALTHCHECK
all ask this, so "healthy" means the same thing everywhere: the instance holds its
liveliness token and answers its own health query (``keys.instance_key``) in time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, Reason
from grasp_bus.messages import HealthReply
from grasp_runtime.client import alive_instances, call
from grasp_runtime.presence import presence_of


class State(StrEnum):
    """What a probe found."""

    ALIVE = "alive"  # answered its health query in time
    HUNG = "hung"  # holds its liveliness token but did not answer (or answered an error)
    ABSENT = "absent"  # no liveliness token: not running, or not reachable


@dataclass(frozen=True)
class Health:
    """One instance's probe result; ``reply`` is its HealthReply when it answered."""

    service: str
    instance: str
    state: State
    reply: HealthReply | None = None
    error: str = ""  # why it is not alive, in words
    reason: Reason | None = None  # why it is not alive, for code

    @property
    def pid(self) -> int | None:
        """The instance's process id, when it answered."""
        return self.reply.pid if self.reply else None

    @property
    def uptime_s(self) -> float | None:
        """Seconds since the instance started, when it answered."""
        return self.reply.uptime_s if self.reply else None

    def as_dict(self) -> dict:
        """The row ``grasp status --json`` and the console show."""
        if self.reply is None:
            return {"id": self.instance, "state": str(self.state), "error": self.error}
        return {
            "id": self.instance,
            "state": str(self.state),
            "pid": self.pid,
            "uptime_s": self.uptime_s,
        }


def probe(session: zenoh.Session, service: str, instance: str, timeout: float) -> Health:
    """Ask one instance for its health; never raises a BusError (the result says what failed)."""
    key = keys.instance_key(service, instance, keys.HEALTH)
    try:
        reply = call(session, key, None, HealthReply, timeout=timeout)
    except BusError as err:
        gone = err.reason in (Reason.NOBODY, Reason.GONE) or (
            err.reason == Reason.ZERO_REPLIES
            and instance not in presence_of(session).refresh(service, timeout=timeout)
        )  # no token (any more): absent; a token and no answer: hung
        state = State.ABSENT if gone else State.HUNG
        return Health(service, instance, state, error=err.message, reason=err.reason)
    return Health(service, instance, State.ALIVE, reply=reply)


def probe_service(session: zenoh.Session, service: str, timeout: float) -> list[Health]:
    """Probe every instance that holds a liveliness token now (asked of the router)."""
    found = alive_instances(session, service, timeout=timeout)
    return [probe(session, service, keys.instance_of(k), timeout) for k in found]


def overall(rows: list[Health]) -> State:
    """A service's state from its instances: absent (none), alive (all alive) or hung."""
    if not rows:
        return State.ABSENT
    return State.ALIVE if all(r.state == State.ALIVE for r in rows) else State.HUNG
