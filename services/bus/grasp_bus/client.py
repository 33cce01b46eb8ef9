"""Calling a service over the bus: one get() with a timeout, one typed reply or a BusError.

A timeout, an error reply and zero replies are all failures, each with a message that says
which key failed and why, so a caller never mistakes silence for success.
"""

from __future__ import annotations

import time
from typing import TypeVar

import msgspec
import zenoh

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import ErrorReply, decode, encode

T = TypeVar("T", bound=msgspec.Struct)

DEFAULT_TIMEOUT = 5.0


def _error_from_reply(key: str, err: zenoh.ReplyError) -> BusError:
    raw = err.payload.to_bytes()
    try:
        reply = decode(raw, ErrorReply)
        who = f"{reply.service} " if reply.service else ""
        return BusError(reply.code, f"{who}{key}: {reply.message}")
    except BusError:
        text = raw.decode("utf-8", "replace")
        if "timeout" in text.lower():
            return BusError(ErrorCode.TIMEOUT, f"{key}: no answer in time ({text})")
        return BusError(ErrorCode.INTERNAL, f"{key}: error reply {text!r}")


def call(
    session: zenoh.Session,
    key: str,
    request: msgspec.Struct | None,
    reply_type: type[T],
    timeout: float = DEFAULT_TIMEOUT,
    payload: bytes | None = None,
) -> T:
    """Query ``key`` and return the first reply decoded as ``reply_type``.

    ``payload`` overrides the encoded request (tests use it to send garbage).
    """
    data = payload if payload is not None else (encode(request) if request is not None else b"")
    start = time.monotonic()
    replies = session.get(key, payload=data, timeout=timeout)
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), reply_type)
        raise _error_from_reply(key, reply.err)
    waited = time.monotonic() - start
    if waited >= timeout * 0.95:
        raise BusError(ErrorCode.TIMEOUT, f"{key}: no reply within {timeout:.1f} s")
    raise BusError(
        ErrorCode.NO_REPLY, f"{key}: zero replies (no service answers this key; is it running?)"
    )


def call_retry(
    session: zenoh.Session,
    key: str,
    request: msgspec.Struct | None,
    reply_type: type[T],
    timeout: float = DEFAULT_TIMEOUT,
    startup: float = 5.0,
) -> T:
    """Like call(), but retry zero-replies for up to ``startup`` s (routes settling at start)."""
    deadline = time.monotonic() + startup
    while True:
        try:
            return call(session, key, request, reply_type, timeout=timeout)
        except BusError as err:
            if err.code != ErrorCode.NO_REPLY or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def wait_alive(session: zenoh.Session, service: str, timeout: float = 30.0) -> list[str]:
    """Wait until at least one instance of ``service`` holds its liveliness token."""
    from grasp_bus.keys import alive

    deadline = time.monotonic() + timeout
    while True:
        tokens = alive_instances(session, service, timeout=1.0)
        if tokens:
            return tokens
        if time.monotonic() > deadline:
            raise BusError(
                ErrorCode.TIMEOUT, f"{alive(service)}: no live instance after {timeout:.0f} s"
            )
        time.sleep(0.1)


def alive_instances(session: zenoh.Session, service: str, timeout: float = 1.0) -> list[str]:
    """Keys of the live instances of a service (its liveliness tokens)."""
    from grasp_bus.keys import alive

    replies = session.liveliness().get(alive(service), timeout=timeout)
    return [str(r.ok.key_expr) for r in replies if r.ok is not None]
