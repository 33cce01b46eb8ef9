"""Putting a message on the bus with the encoding that names it (every zgrasp put)."""

from __future__ import annotations

import msgspec
import zenoh

from grasp_bus.messages import encode, encoding_of


def put(publisher: zenoh.Publisher, msg: msgspec.Struct) -> None:
    """``publisher.put`` of ``msg`` as msgpack, encoding ``application/msgpack;grasp.v3.<Type>``."""
    publisher.put(encode(msg), encoding=zenoh.Encoding(encoding_of(msg)))


def reply(query: zenoh.Query, msg: msgspec.Struct) -> None:
    """Answer ``query`` with ``msg``, its encoding naming the type."""
    query.reply(query.key_expr, encode(msg), encoding=zenoh.Encoding(encoding_of(msg)))


def reply_err(query: zenoh.Query, msg: msgspec.Struct) -> None:
    """An error reply (an ErrorReply), its encoding naming the type."""
    query.reply_err(encode(msg), encoding=zenoh.Encoding(encoding_of(msg)))
