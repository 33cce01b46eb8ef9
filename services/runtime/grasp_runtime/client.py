"""Calling a service over the bus: one instance, one typed reply, or a BusError that says why.

A timeout, an error reply and zero replies are all failures, each with a message that says
which service failed and what happened to it, so a caller never mistakes silence for success.

Replicas: a call goes to one instance of the service, chosen from the liveliness tokens
(``grasp_runtime.presence``) round-robin, instances that failed recently last, and addressed by
its own key (``keys.instance_key``), so no two replicas do the same work. While waiting, the
caller watches that instance's token: if it vanishes (died, frozen past its lease, cut off)
the call ends at once instead of at its timeout. Idempotent resources (detect, estimate,
capture, ...) then retry once on another instance; motions and picks never retry.

Bound calls: ``instance=`` sends the call to that one instance and no other (the planner binds
every call of a pick to the sim it started with: one pick, one arm); its token is watched the
same way, and nothing is retried elsewhere.
"""

from __future__ import annotations

import contextlib
import contextvars
import itertools
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TypeVar

import msgspec
import zenoh

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_bus.messages import ErrorReply, decode, encode
from grasp_runtime import security
from grasp_runtime.presence import presence_of

T = TypeVar("T", bound=msgspec.Struct)

DEFAULT_TIMEOUT = 5.0
SUSPECT_S = 30.0  # an instance that timed out is tried last for this long
# Resources a second instance may answer again after the first failed (no side effects).
IDEMPOTENT = {
    "detect",
    "detect-priority",
    "estimate",
    "capture",
    "state",
    "robot",
    "truth",
    "trace",
    "health",
    "stop",
}
_WATCH_PERIOD = 0.05

_suspects: dict[str, float] = {}  # instance id -> monotonic time it last failed
# Zenoh's own error reply when a get() runs out of time; recognised here and nowhere else.
ZENOH_TIMEOUT = b"Timeout"
_rr = itertools.count()
_lock = threading.Lock()


@dataclass
class CallCounter:
    """Bus traffic of the calls made inside one ``count_calls()`` block (round trips, bytes).

    A pick reports its own share this way, so its cost on the bus is a number, not a guess,
    and no other call of the process (a health probe, another request) leaks into it.
    """

    calls: int = 0
    bytes_out: int = 0
    bytes_in: int = 0
    by_resource: dict[str, int] = field(default_factory=dict)

    def add(self, resource: str, sent: int, received: int) -> None:
        """Count one round trip."""
        self.calls += 1
        self.bytes_out += sent
        self.bytes_in += received
        self.by_resource[resource] = self.by_resource.get(resource, 0) + 1

    def totals(self) -> dict[str, int]:
        """calls, bytes_out and bytes_in (what PickResult.bus reports)."""
        return {"calls": self.calls, "bytes_out": self.bytes_out, "bytes_in": self.bytes_in}


_counters: contextvars.ContextVar[tuple[CallCounter, ...]] = contextvars.ContextVar(
    "grasp_call_counters", default=()
)


@contextlib.contextmanager
def count_calls() -> Iterator[CallCounter]:
    """Count every call() made in this block, in this thread or task (blocks may nest).

    A contextvar, not a process-wide counter: calls made by other threads at the same time
    are not counted (a thread started inside the block starts with an empty context).
    """
    counter = CallCounter()
    token = _counters.set((*_counters.get(), counter))
    try:
        yield counter
    finally:
        _counters.reset(token)


@dataclass
class _Outcome:
    ok: bytes | None = None
    err: bytes | None = None
    why: Reason | None = None  # TIMEOUT, ZERO_REPLIES or GONE when there is no reply


def _error_from_reply(key: str, raw: bytes, service: str) -> BusError:
    why = Reason.ERROR_REPLY
    try:
        reply = decode(raw, ErrorReply)
    except BusError:
        text = raw.decode("utf-8", "replace")
        return BusError(
            ErrorCode.INTERNAL, f"{key}: error reply {text!r}", service=service, reason=why
        )
    who = f"{reply.service} " if reply.service else ""
    if reply.code not in ErrorCode._value2member_map_:
        msg = f"{who}{key}: unknown error code {reply.code!r}: {reply.message}"
        return BusError(ErrorCode.INTERNAL, msg, service=reply.service, reason=why)
    msg = f"{who}{key}: {reply.message}"
    return BusError(ErrorCode(reply.code), msg, service=reply.service, reason=why)


VANISH_GRACE_S = 1.5  # how long a zero-replies end waits for the instance's token to go


def _query(
    session: zenoh.Session, key: str, data: bytes, timeout: float, token: str | None
) -> _Outcome:
    """One get(); returns the first reply, or why there was none."""
    done = threading.Event()
    out = _Outcome()

    def on_reply(reply: zenoh.Reply) -> None:
        if done.is_set():
            return
        if reply.ok is not None:
            out.ok = reply.ok.payload.to_bytes()
        else:
            raw = reply.err.payload.to_bytes()
            if raw == ZENOH_TIMEOUT:  # zenoh's own: the get ran out of time
                out.why = Reason.TIMEOUT
            else:
                out.err = raw
        done.set()

    cancel = zenoh.CancellationToken()
    session.get(
        key,
        zenoh.handlers.Callback(on_reply, done.set),
        payload=data,
        timeout=timeout,
        consolidation=zenoh.ConsolidationMode.NONE,
        cancellation_token=cancel,
        source_info=zenoh.SourceInfo(session.id, 0),  # who asks, for the services' audits
        # BLOCK (zenoh's default for queries): a dropped query would leave its caller waiting
        # for the whole timeout. A peer whose queue stays full is cut off after 1 s instead
        # (grasp_runtime.config), so a blocked router never stalls the others for long.
    )
    presence = presence_of(session) if token else None
    deadline = time.monotonic() + timeout
    while not done.wait(_WATCH_PERIOD):
        if presence is not None and not presence.is_alive(token):
            out.why = Reason.GONE
            break
        if time.monotonic() > deadline + 0.5:  # zenoh's own timeout should have fired
            out.why = Reason.TIMEOUT
            break
    if out.ok is None and out.err is None:
        cancel.cancel()
        if not out.why:
            late = time.monotonic() >= deadline - 0.05
            out.why = Reason.TIMEOUT if late else Reason.ZERO_REPLIES
        if out.why == Reason.ZERO_REPLIES and presence is not None:
            # the router ends a query when it drops the instance; the token's removal may
            # reach us a moment later (over 0.5 s seen on a loaded CI machine, with the
            # dropped peer's blocked link closing after 1 s): give it that moment, to say
            # what really happened
            gone = presence.wait_gone(token, timeout=VANISH_GRACE_S)
            if not gone:  # the cache may lag the router: ask it which tokens exist now
                service = token.split("/")[1]
                gone = keys.instance_of(token) not in presence.refresh(service, timeout=1.0)
            out.why = Reason.GONE if gone else Reason.ZERO_REPLIES
    return out


def _order(service: str, instances: list[str]) -> list[str]:
    """Round-robin over the instances, those that failed recently last."""
    if not instances:
        return []
    now = time.monotonic()
    with _lock:
        start = next(_rr) % len(instances)
        for inst, t in list(_suspects.items()):
            if now - t > SUSPECT_S:
                del _suspects[inst]
        rotated = instances[start:] + instances[:start]
        return sorted(rotated, key=lambda i: i in _suspects)


def mark_suspect(instance: str) -> None:
    """Try this instance last for a while (it timed out or vanished)."""
    with _lock:
        _suspects[instance] = time.monotonic()


def lost_router(session: zenoh.Session) -> bool:
    """Whether this client session has no router now."""
    try:
        return not session.info.routers_zid() and not session.info.peers_zid()
    except zenoh.ZError:
        return True


def _no_reply_error(
    session: zenoh.Session, service: str, resource: str, inst: str, out: _Outcome, waited: float
) -> BusError:
    name = f"grasp-{service}"
    if lost_router(session):
        return BusError(
            ErrorCode.NO_REPLY,
            f"{name} {resource}: lost the connection to the zenoh router after {waited:.1f} s "
            "(is the router running and reachable?)",
            service="router",
            reason=Reason.NO_ROUTER,
        )
    who = f"{name} (instance {inst})" if inst else name
    if out.why == Reason.GONE:
        return BusError(
            ErrorCode.NO_REPLY,
            f"{who} went away during {resource} after {waited:.1f} s: its liveliness token "
            "vanished (the process died, froze until its lease ran out, or was cut off)",
            service=name,
            reason=Reason.GONE,
        )
    if out.why == Reason.TIMEOUT:
        return BusError(
            ErrorCode.TIMEOUT,
            f"{who} did not answer {resource} within {waited:.1f} s (hung, overloaded or cut "
            "off; `grasp status` shows hung services)",
            service=name,
            reason=Reason.TIMEOUT,
        )
    if security.active_identity:
        return BusError(
            ErrorCode.NO_REPLY,
            f"{who} gave zero replies to {resource} after {waited:.1f} s although it is on the "
            f"bus: on this secure bus the router's access control answers nothing when it "
            f"denies {security.active_identity!r} the call (or routes are still settling)",
            service=name,
            reason=Reason.DENIED,
        )
    return BusError(
        ErrorCode.NO_REPLY,
        f"{who} gave zero replies to {resource} after {waited:.1f} s (it stopped serving, or "
        "routes are still settling)",
        service=name,
        reason=Reason.ZERO_REPLIES,
    )


def _targets(
    session: zenoh.Session, key: str, instance: str | None, direct: bool
) -> list[tuple[str, str, str | None]]:
    """Where to send a call, in order: (key, instance, token to watch)."""
    try:
        service, version, resource = keys.parse(key)
    except ValueError:
        return [(key, "", None)]
    if instance:  # bound: that instance only, its token watched once this session knows it
        token = keys.alive(service, instance)
        watch = token if presence_of(session).is_alive(token) else None
        return [(keys.instance_key(service, instance, resource, version), instance, watch)]
    if not direct:
        presence = presence_of(session)
        insts = presence.instances(service) or presence.refresh(service)
        targets = [
            (keys.instance_key(service, inst, resource, version), inst, keys.alive(service, inst))
            for inst in _order(service, insts)
        ]
        if targets:
            return targets
    return [(key, keys.instance_in(key), None)]


def call(
    session: zenoh.Session,
    key: str,
    request: msgspec.Struct | None,
    reply_type: type[T],
    timeout: float = DEFAULT_TIMEOUT,
    payload: bytes | None = None,
    retry: bool | None = None,
    instance: str | None = None,
) -> T:
    """Query one instance of the service behind ``key``; return its reply as ``reply_type``.

    ``payload`` overrides the encoded request (tests use it to send garbage). ``retry``
    (default: idempotent resources) allows one more try on another instance after a timeout,
    zero replies or a vanished instance; error replies are never retried. ``instance`` binds
    the call to that instance of the service: only it is asked, its token watched.
    """
    data = payload if payload is not None else (encode(request) if request is not None else b"")
    try:
        service, _, resource = keys.parse(key)
    except ValueError:
        service, _, resource = "", "", ""
    name = f"grasp-{service}" if service else key
    limit = limits.request_limit(service, resource)
    if service and len(data) > limit:
        raise BusError(
            ErrorCode.PAYLOAD_TOO_LARGE,
            f"{name} {resource}: the {len(data)}-byte request exceeds the {limit}-byte limit "
            "(refused before sending)",
            service=name,
            reason=Reason.NOT_SENT,
        )
    direct = not service or bool(keys.instance_in(key)) or bool(instance)
    targets = _targets(session, key, instance, direct)
    if retry is None:
        retry = resource in IDEMPOTENT
    tries = targets[: 2 if retry else 1]
    err: BusError | None = None
    for qkey, inst, token in tries:
        start = time.monotonic()
        out = _query(session, qkey, data, timeout, token)
        for counter in _counters.get():
            counter.add(resource, len(data), len(out.ok or out.err or b""))
        if out.ok is not None:
            return decode(out.ok, reply_type)
        if out.err is not None:
            raise _error_from_reply(key, out.err, name)
        if inst:
            mark_suspect(inst)
            if out.why == Reason.ZERO_REPLIES and token:
                presence_of(session).forget(token)  # nothing serves it: a stale token
        err = _no_reply_error(session, service, resource, inst, out, time.monotonic() - start)
        if err.reason == Reason.NO_ROUTER:
            break
    nobody = not direct and len(targets) == 1 and targets[0][1] == "" and service
    if err is not None and nobody and err.reason in (Reason.ZERO_REPLIES, Reason.DENIED):
        err = BusError(
            ErrorCode.NO_REPLY,
            f"{key}: zero replies: no {name} is on the bus (no liveliness token; is it running?"
            + (
                f" Or the access control denies {security.active_identity!r} this call.)"
                if security.active_identity
                else ")"
            ),
            service=name,
            reason=Reason.NOBODY,
        )
    assert err is not None
    raise err


def call_retry(
    session: zenoh.Session,
    key: str,
    request: msgspec.Struct | None,
    reply_type: type[T],
    timeout: float = DEFAULT_TIMEOUT,
    startup: float = 5.0,
    instance: str | None = None,
) -> T:
    """Like call(), but keep trying for up to ``startup`` s while nothing can answer.

    Decided by ``BusError.reason`` (see RETRY_ALWAYS, RETRY_IDEMPOTENT): nobody on the bus is
    retried for every resource (routes settling at start-up, a service being replaced); an
    instance that went away or gave zero replies only for idempotent resources (IDEMPOTENT),
    where asking again cannot repeat an action. Timeouts, error replies, a lost router and
    requests refused before sending are never retried here.
    """
    try:
        resource = keys.parse(key)[2]
    except ValueError:
        resource = ""
    deadline = time.monotonic() + startup
    while True:
        try:
            return call(session, key, request, reply_type, timeout=timeout, instance=instance)
        except BusError as err:
            if not retries(err.reason, resource) or time.monotonic() > deadline:
                raise
            time.sleep(0.1)


RETRY_ALWAYS = frozenset({Reason.NOBODY})
RETRY_IDEMPOTENT = frozenset({Reason.NOBODY, Reason.GONE, Reason.ZERO_REPLIES})


def retries(reason: Reason | None, resource: str) -> bool:
    """Whether call_retry asks again after a failure of this reason on this resource."""
    allowed = RETRY_IDEMPOTENT if resource in IDEMPOTENT else RETRY_ALWAYS
    return reason in allowed


def wait_alive(session: zenoh.Session, service: str, timeout: float = 30.0) -> list[str]:
    """Wait until at least one instance of ``service`` holds its liveliness token."""
    deadline = time.monotonic() + timeout
    while True:
        tokens = alive_instances(session, service, timeout=1.0)
        if tokens:
            return tokens
        if time.monotonic() > deadline:
            raise BusError(
                ErrorCode.TIMEOUT,
                f"{keys.alive(service)}: no live instance after {timeout:.0f} s",
                reason=Reason.NOBODY,
            )
        time.sleep(0.1)


def alive_instances(session: zenoh.Session, service: str, timeout: float = 1.0) -> list[str]:
    """Keys of the live instances of a service (its liveliness tokens), asked of the router."""
    replies = session.liveliness().get(keys.alive(service), timeout=timeout)
    return [str(r.ok.key_expr) for r in replies if r.ok is not None]
