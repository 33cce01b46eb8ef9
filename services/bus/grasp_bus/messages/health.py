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
