"""Errors that cross the bus: a code a program can branch on and a message a person can read.

``ErrorCode`` says what failed (it travels in error replies); ``Reason`` says, on the caller's
side, why a call got no good reply (timeout, zero replies, the instance went away, ...), so
retry logic branches on it and never on the message text.
"""

from __future__ import annotations

from enum import StrEnum


class ErrorCode(StrEnum):
    """Error codes carried by error replies and raised by bus calls."""

    BAD_REQUEST = "bad_request"  # payload does not decode or fails validation
    VERSION_MISMATCH = "version_mismatch"  # key version the service does not speak
    UNKNOWN_RESOURCE = "unknown_resource"  # no such resource on this service
    PAYLOAD_TOO_LARGE = "payload_too_large"
    OUT_OF_LIMITS = "out_of_limits"  # joint limits, workspace, velocity
    NOT_FOUND = "not_found"  # e.g. the requested object is not in view
    BUSY = "busy"  # one arm does one thing at a time
    TIMEOUT = "timeout"  # caller side: no answer in time
    NO_REPLY = "no_reply"  # caller side: zero replies (nobody serves the key)
    INTERNAL = "internal"  # the service failed; its log has the trace
    FAILED = "failed"  # the action ran but did not achieve its goal


class Reason(StrEnum):
    """Why a bus call ended without a good reply (set by grasp_runtime.client.call).

    Zenoh's access control answers a denied query with silence (zero replies, no error), so
    DENIED is what a secure session calls zero replies from an instance that is on the bus;
    on an open bus the same outcome is ZERO_REPLIES.
    """

    TIMEOUT = "timeout"  # the instance holds its token but did not answer in time
    ZERO_REPLIES = "zero_replies"  # the query ended with no reply (stopped serving, settling)
    NOBODY = "nobody"  # no instance of the service is on the bus (no liveliness token)
    GONE = "gone"  # the instance's liveliness token vanished during the call
    NO_ROUTER = "no_router"  # this session lost its router
    DENIED = "denied"  # secure bus: zero replies from an instance that is there (access control)
    ERROR_REPLY = "error_reply"  # the service answered with an error reply (see the code)
    NOT_SENT = "not_sent"  # refused on the caller's side before sending (e.g. too large)


class BusError(Exception):
    """A failure of a bus call or of a request, with a machine-readable code.

    ``reason`` is set when the error comes from a call (None for errors a handler raises).
    """

    def __init__(
        self,
        code: ErrorCode,
        message: str,
        service: str = "",
        reason: Reason | None = None,
    ) -> None:
        code = ErrorCode(code)  # a ValueError names an unknown code at once
        super().__init__(f"[{code}] {message}")
        self.code = code
        self.message = message
        self.service = service  # the service at fault, when the caller knows it
        self.reason = reason
