"""Errors that cross the bus: a code a program can branch on and a message a person can read."""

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


class BusError(Exception):
    """A failure of a bus call or of a request, with a machine-readable code."""

    def __init__(self, code: ErrorCode | str, message: str, service: str = "") -> None:
        super().__init__(f"[{code}] {message}")
        self.code = ErrorCode(code) if code in ErrorCode._value2member_map_ else code
        self.message = message
        self.service = service  # the service at fault, when the caller knows it
