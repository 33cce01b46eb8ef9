"""Health queries every service answers, and the payload of every error reply."""

from __future__ import annotations

from grasp_bus.messages.core import Message


class HealthRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Is this instance answering? (every service serves ``health``)."""


class HealthReply(Message, kw_only=True, forbid_unknown_fields=True):
    """One instance's health: answered on the same worker pool as every other query."""

    service: str
    instance: str
    pid: int
    uptime_s: float
    in_flight: int = 0  # queries being answered now
    answered: int = 0  # queries answered since start


class ErrorReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Payload of every error reply."""

    code: str
    message: str
    service: str = ""


class Tap(Message, kw_only=True, forbid_unknown_fields=True):
    """What one query did, published by the service on grasp/<svc>/v3/tap/<resource>.

    Queries are invisible to subscribers, so this is how a recorder sees every trajectory,
    gripper command, reset, stop, pick and detection. ``request`` and ``reply`` are the exact
    msgpack payloads (a request that carries an image is left out: the frame is on its own
    channel, and the reply's ``seq`` names it).
    """

    service: str
    instance: str
    resource: str
    stamp: float  # wall clock when the reply went out
    duration_s: float
    request_type: str
    request: bytes | None = None
    reply_type: str = ""
    reply: bytes | None = None
    error: ErrorReply | None = None
