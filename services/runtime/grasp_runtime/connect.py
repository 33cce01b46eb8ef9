"""First contact: open a client session, or say in words why no router answered.

zenoh's own failure is its internal text with a source location of the zenoh build
("Unable to connect to any of [Single(tcp/127.0.0.1:7447)]. Timeout! at .../orchestrator.rs:388"),
after a wait as long as the caller's reply timeout. A newcomer needs the endpoint that was
tried, how long, and what to start; zenoh's text stays available for ``-v``.
"""

from __future__ import annotations

import json

import zenoh

# How long a command-line client waits for the router before it says none is there: a local
# router answers a TCP connect in milliseconds, so this only bounds the wait for no router.
FIRST_CONTACT_S = 1.0
START_HINT = "start the stack (`grasp-stack`, or `docker compose up`)"


class Unreachable(Exception):
    """No router answered at ``endpoints`` within ``seconds``; ``detail`` is zenoh's text."""

    def __init__(self, endpoints: list[str], seconds: float | None, detail: str) -> None:
        self.endpoints, self.seconds, self.detail = endpoints, seconds, detail
        where = ", ".join(endpoints) or "the configured endpoints"
        within = f" within {seconds:g} s" if seconds is not None else ""
        super().__init__(f"no zenoh router answered at {where}{within}")

    def explain(self, verbose: bool = False) -> str:
        """The message for people: what failed, what to start, and zenoh's text if verbose."""
        text = f"{self}: {START_HINT}, or point -e / GRASP_ZENOH_CONNECT at a running router"
        return f"{text}\n  zenoh: {self.detail}" if verbose else text


def endpoints_of(conf: zenoh.Config) -> list[str]:
    """The endpoints a config connects to (empty when it has none)."""
    try:
        eps = json.loads(conf.get_json("connect/endpoints"))
    except (zenoh.ZError, ValueError, TypeError):
        return []
    if isinstance(eps, dict):  # per-mode form: {"client": [...], ...}
        eps = eps.get("client", [])
    return [str(e) for e in eps] if isinstance(eps, list) else []


def open_session(conf: zenoh.Config, seconds: float | None = None) -> zenoh.Session:
    """``zenoh.open(conf)``; a router that does not answer raises Unreachable.

    ``seconds`` is the connect timeout the config was built with (for the message only).
    """
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        raise Unreachable(endpoints_of(conf), seconds, str(err).strip()) from err
