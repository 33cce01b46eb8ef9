"""Serving a service on the bus: one queryable per service, dispatch by resource.

A single queryable on ``grasp/<service>/**`` lets the service answer a wrong key version or an
unknown resource with an error reply that says so, instead of the caller seeing silence. A
second one on ``grasp/<service>/i-<instance>/**`` (which the shared one does not match) is how
grasp_runtime.client addresses one replica. Every service answers ``health`` on the same worker
pool as its other queries, so a jammed service reads as hung. Queries are handled on a small
thread pool so a long request (a trajectory) never blocks Zenoh's own threads; handlers that
must not overlap take their own locks.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import msgspec
import zenoh

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import ErrorReply, HealthReply, HealthRequest, Tap, decode, encode
from grasp_runtime import publish

log = logging.getLogger(__name__)

DEFAULT_MAX_PAYLOAD = limits.DEFAULT_REQUEST
INSTANCE_FILE_ENV = "GRASP_INSTANCE_FILE"  # where a service writes "<name> <instance>" (images)
_current = threading.local()  # the query each pool thread is answering (for the audit)


def caller_session() -> str:
    """The zenoh id of the session whose query this thread is answering ("" if it sent none).

    It is the query's source_info, which the caller chooses (grasp_runtime.client sends its
    own session's id): a record of what the caller said, not a proof (see grasp_runtime.audit).
    """
    return getattr(_current, "session", "")


def _source_of(query: zenoh.Query) -> str:
    info = query.source_info
    return str(info.source_id.zid) if info is not None else ""


@dataclass
class Handler:
    """A resource: the request type it decodes and the function that answers it."""

    request_type: type[msgspec.Struct]
    fn: Callable[[msgspec.Struct], msgspec.Struct]
    max_payload: int = DEFAULT_MAX_PAYLOAD


class Service:
    """Serve ``handlers`` under ``grasp/<name>/v3/`` and hold the service's liveliness token."""

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        handlers: dict[str, Handler],
        workers: int = 4,
        instance: str | None = None,
    ) -> None:
        self.session = session
        self.name = name
        self.handlers = {**handlers, keys.HEALTH: Handler(HealthRequest, self._health)}
        self.instance = instance or uuid.uuid4().hex[:12]
        self._started = time.monotonic()
        self._count_lock = threading.Lock()
        self._in_flight = 0
        self._answered = 0
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=f"{name}-q")
        self._closed = threading.Event()
        self._queryables = [
            session.declare_queryable(keys.service_space(name), self._on_query),
            session.declare_queryable(keys.instance_space(name, self.instance), self._on_query),
        ]
        self._taps = {  # publishers of the tapped resources (keys.TAPPED), declared up front
            r: session.declare_publisher(
                keys.tap(name, r), congestion_control=zenoh.CongestionControl.DROP
            )
            for (svc, r) in keys.TAPPED
            if svc == name and r in self.handlers
        }
        self._token = session.liveliness().declare_token(keys.alive(name, self.instance))
        log.info("grasp-%s serving %s (instance %s)", name, keys.service_space(name), self.instance)
        instance_file = os.environ.get(INSTANCE_FILE_ENV)
        if instance_file:
            with contextlib.suppress(OSError), open(instance_file, "w") as f:  # HEALTHCHECK
                f.write(f"{name} {self.instance}\n")

    def _health(self, _req: HealthRequest) -> HealthReply:
        with self._count_lock:
            in_flight, answered = self._in_flight - 1, self._answered  # minus this query
        return HealthReply(
            service=f"grasp-{self.name}",
            instance=self.instance,
            pid=os.getpid(),
            uptime_s=round(time.monotonic() - self._started, 3),
            in_flight=max(0, in_flight),
            answered=answered,
        )

    def _on_query(self, query: zenoh.Query) -> None:
        if self._closed.is_set():
            query.drop()
            return
        try:
            self._pool.submit(self._handle, query)
        except RuntimeError:  # pool shut down
            query.drop()

    def _reply_error(self, query: zenoh.Query, code: ErrorCode, message: str) -> None:
        log.warning("%s -> %s: %s", query.key_expr, code, message)
        publish.reply_err(
            query, ErrorReply(code=str(code), message=message, service=f"grasp-{self.name}")
        )

    def _tap(self, resource, handler, payload: bytes, t0: float, reply=None, error=None) -> None:
        """Publish what this query did, if its resource is tapped (keys.TAPPED)."""
        image = keys.TAPPED.get((self.name, resource))
        if image is None or handler is None:
            return
        pub = self._taps.get(resource)
        if pub is None:
            return
        tap = Tap(
            service=self.name,
            instance=self.instance,
            resource=resource,
            stamp=time.time(),
            duration_s=time.monotonic() - t0,
            request_type=handler.request_type.__name__,
            request=None if image else payload,
            reply_type=type(reply).__name__ if reply is not None else "",
            reply=encode(reply) if reply is not None else None,
            error=None
            if error is None
            else ErrorReply(code=str(error[0]), message=error[1], service=f"grasp-{self.name}"),
        )
        try:  # a lost tap is only a lost record: it never touches the reply already sent
            publish.put(pub, tap)
        except zenoh.ZError as err:
            log.debug("tap of %s not published: %s", resource, err)

    def _handle(self, query: zenoh.Query) -> None:
        if self._closed.is_set():  # queued when close began: end it now (zero replies), so
            query.drop()  # the caller tries another instance instead of waiting
            return
        key = str(query.key_expr)
        t0 = time.monotonic()
        resource = ""
        handler = None
        with self._count_lock:
            self._in_flight += 1
        try:
            try:
                _, version, resource = keys.parse(key)
            except ValueError as err:
                raise BusError(ErrorCode.UNKNOWN_RESOURCE, str(err)) from None
            if version != keys.VERSION:
                raise BusError(
                    ErrorCode.VERSION_MISMATCH,
                    f"grasp-{self.name} speaks {keys.VERSION}, the query asked for {version}",
                )
            handler = self.handlers.get(resource)
            if handler is None:
                known = ", ".join(sorted(self.handlers)) or "none"
                raise BusError(
                    ErrorCode.UNKNOWN_RESOURCE,
                    f"grasp-{self.name} has no resource {resource!r} (known: {known})",
                )
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if len(payload) > handler.max_payload:
                raise BusError(
                    ErrorCode.PAYLOAD_TOO_LARGE,
                    f"payload of {len(payload)} bytes exceeds the {handler.max_payload}-byte "
                    f"limit of {resource}",
                )
            request = decode(payload, handler.request_type)
            _current.session = _source_of(query)
            reply = handler.fn(request)
            publish.reply(query, reply)  # congestion control: the query's
            self._tap(resource, handler, payload, t0, reply=reply)
        except BusError as err:
            self._reply_error(query, err.code, err.message)
            self._tap(resource, handler, payload, t0, error=(err.code, err.message))
        except Exception as err:  # a handler bug must not kill the service
            log.exception("handler for %s failed", key)
            self._reply_error(query, ErrorCode.INTERNAL, f"{type(err).__name__}: {err}")
        finally:
            query.drop()
            with self._count_lock:
                self._in_flight -= 1
                self._answered += 1

    def close(self) -> None:
        """Stop taking queries, answer the ones in flight, then withdraw the liveliness token.

        In that order a caller waiting on this instance gets its reply (it watches the token),
        and new callers are sent elsewhere as soon as the queryables are gone.
        """
        self._closed.set()
        for q in self._queryables:
            q.undeclare()
        self._pool.shutdown(wait=True)
        for pub in self._taps.values():
            pub.undeclare()
        self._token.undeclare()


class Closeable(Protocol):
    """Anything a service entry point starts on a session and must close at the end."""

    def close(self) -> None:
        """Stop serving."""


STOP_WITHIN = 2.0  # s from SIGTERM to exit, whatever the bus is doing


def _bounded(fn: Callable[[], object], seconds: float) -> bool:
    """Run ``fn`` in a daemon thread; whether it finished within ``seconds``."""
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    t.join(seconds)
    return not t.is_alive()


def serve_until_signal(
    conf: zenoh.Config, start: Callable[[zenoh.Session], Closeable], name: str, banner: str = ""
) -> int:
    """Open a session, start a service on it, serve until SIGINT/SIGTERM, then close cleanly.

    Every service's main() ends here, so they all stop the same way (the local stack and the
    tests send SIGTERM and expect a clean exit 0) and within STOP_WITHIN seconds: closing the
    service and then the session each get a bounded time (a zenoh session whose router is
    gone or frozen blocks in close while it reconnects); past it the process exits anyway.
    """
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    svc_log = logging.getLogger(name)
    session = zenoh.open(conf)
    try:
        svc = start(session)
    except BaseException:
        _bounded(session.close, STOP_WITHIN)
        raise
    svc_log.info("%s up%s", name, f" ({banner})" if banner else "")
    stop.wait()
    t0 = time.monotonic()
    clean = _bounded(svc.close, STOP_WITHIN * 0.6)
    clean = _bounded(session.close, max(0.1, STOP_WITHIN * 0.9 - (time.monotonic() - t0))) and clean
    svc_log.info("%s stopped%s", name, "" if clean else " (a close did not finish in time)")
    if not clean:
        for h in logging.getLogger().handlers:
            h.flush()
        os._exit(0)
    return 0
