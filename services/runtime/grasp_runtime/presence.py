"""Who is on the bus: a live cache of every zgrasp liveliness token, with departure callbacks.

Callers use it to address one instance of a replicated service, to notice at once that the
instance they wait for went away (SIGKILL: at once; frozen or cut off: when its lease lapses),
and to say so in words. The sim uses it to stop a motion whose owner has gone. When this
session loses its router every remote token is withdrawn, so that shows up here too.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from grasp_bus import keys

log = logging.getLogger(__name__)

ALL_TOKENS = f"{keys.PREFIX}/*/*/*/*"  # grasp/<service>/v3/alive|stream/<instance>


class Presence:
    """A liveliness subscriber (with history) kept as a set of live token keys."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self._lock = threading.Lock()
        self._live: dict[str, float] = {}  # token key -> monotonic time it appeared
        self._gone: dict[str, float] = {}  # token key -> monotonic time it went
        self._listeners: list[Callable[[str], None]] = []
        self._changed = threading.Condition(self._lock)
        # Live changes first, then the tokens present now: a token that went in between is
        # not brought back by the (later) answer, as history=True could.
        self._sub = session.liveliness().declare_subscriber(ALL_TOKENS, self._on_sample)
        self._seed()

    def _seed(self, timeout: float = 2.0) -> None:
        try:
            replies = self.session.liveliness().get(ALL_TOKENS, timeout=timeout)
            found = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        except zenoh.ZError:
            return
        now = time.monotonic()
        with self._lock:
            for k in found:
                if k not in self._gone:
                    self._live.setdefault(k, now)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        now = time.monotonic()
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live[key] = now
                self._gone.pop(key, None)
                listeners: list[Callable[[str], None]] = []
            else:
                self._live.pop(key, None)
                self._gone[key] = now
                listeners = list(self._listeners)
            self._changed.notify_all()
        for fn in listeners:
            try:
                fn(key)
            except Exception:  # a listener bug must not stop the others
                log.exception("presence listener failed for %s", key)

    def on_departure(self, fn: Callable[[str], None]) -> None:
        """Call ``fn(token_key)`` whenever a token goes (from a Zenoh thread: keep it short)."""
        with self._lock:
            self._listeners.append(fn)

    def is_alive(self, token: str) -> bool:
        """Whether this token is live now."""
        with self._lock:
            return token in self._live

    def wait_alive(self, tokens: list[str], timeout: float) -> list[str]:
        """Wait up to ``timeout`` s until every token is live; return those still missing."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while True:
                missing = [t for t in tokens if t not in self._live]
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._changed.wait(left)

    def wait_gone(self, token: str, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a token to go; whether it is gone."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while token in self._live:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._changed.wait(left)
            return True

    def instances(self, service: str, kind: str = "alive") -> list[str]:
        """Instance ids of a service holding ``alive`` (or ``stream``) tokens, sorted."""
        prefix = f"{keys.PREFIX}/{service}/{keys.VERSION}/{kind}/"
        with self._lock:
            return sorted(k[len(prefix) :] for k in self._live if k.startswith(prefix))

    def refresh(self, service: str, timeout: float = 1.0) -> list[str]:
        """Ask the router for a service's tokens now (a fresh session's cache may lag)."""
        try:
            replies = self.session.liveliness().get(keys.alive(service), timeout=timeout)
            found = [str(r.ok.key_expr) for r in replies if r.ok is not None]
        except zenoh.ZError:
            found = []
        now = time.monotonic()
        prefix = f"{keys.PREFIX}/{service}/{keys.VERSION}/alive/"
        with self._lock:
            for k in [k for k in self._live if k.startswith(prefix) and k not in found]:
                del self._live[k]  # the router no longer has it
            for k in found:
                self._live.setdefault(k, now)
        return self.instances(service)

    def forget(self, token: str) -> None:
        """Drop a token nobody answers for (a query to it found no queryable)."""
        with self._lock:
            if self._live.pop(token, None) is not None:
                self._gone[token] = time.monotonic()

    def close(self) -> None:
        """Stop watching."""
        self._sub.undeclare()


_shared: dict[int, Presence] = {}
_shared_lock = threading.Lock()


def presence_of(session: zenoh.Session) -> Presence:
    """The one Presence of a session (made on first use)."""
    with _shared_lock:
        p = _shared.get(id(session))
        if p is None or p.session is not session:
            p = _shared[id(session)] = Presence(session)
        return p


def declare_client_token(session: zenoh.Session, service: str = "operator") -> tuple[object, str]:
    """A liveliness token for a client (the CLI, a test): ``(token, key)``.

    A motion or pick request names it as its owner, so the arm stops when the client goes.
    """
    import uuid

    key = keys.alive(service, uuid.uuid4().hex[:12])
    return session.liveliness().declare_token(key), key
