"""How grasp-stack heals, kept apart from the processes it runs.

The restart policy and each process's restart record are plain data and one decision
(restart after a backoff, or give up past the limit), so they can be read and tested without
starting anything; grasp_ops.stack spawns, watches and stops the processes.
"""

from __future__ import annotations

import logging
import subprocess
from dataclasses import dataclass, field


@dataclass
class Policy:
    """How the stack heals: restarts with backoff and a limit, hung services killed.

    Like ROS 2 launch's ``respawn`` and dora's ``restart_policy``: a crashed process is
    restarted after ``backoff`` s, doubling up to ``max_backoff``; after ``max_restarts``
    within ``window`` s it is given up (logged) and the rest keeps running. A process whose
    instance has not answered ``health`` for ``hung_after`` s (0: never) is killed and
    restarted like a crash. While the router itself is down nobody can answer, so services
    are not judged then.
    """

    max_restarts: int = 5
    window: float = 120.0
    backoff: float = 0.5
    max_backoff: float = 10.0
    hung_after: float = 8.0
    health_period: float = 1.0
    health_timeout: float = 1.5


@dataclass
class Child:
    """One supervised process and its restart record."""

    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    started: float = 0.0
    last_ok: float = 0.0  # monotonic time of its last health answer (0: none yet)
    restarts: list[float] = field(default_factory=list)
    due: float | None = None  # when to start it again
    gave_up: bool = False
    events: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        """The pid of the running process, if any."""
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None

    def schedule_restart(self, policy: Policy, why: str, now: float) -> tuple[int, str]:
        """Record that the process ended (``why``): due again after a backoff, or given up.

        Only restarts within ``policy.window`` count towards the limit. Returns the log level
        and the event to report, so the caller logs it and keeps it in ``events``.
        """
        self.restarts = [t for t in self.restarts if now - t < policy.window]
        if len(self.restarts) >= policy.max_restarts:
            self.gave_up, self.proc = True, None
            return (
                logging.ERROR,
                f"{self.name} {why}; gave up after {len(self.restarts)} restarts in "
                f"{policy.window:.0f} s (the rest of the stack keeps running)",
            )
        delay = min(policy.max_backoff, policy.backoff * 2 ** len(self.restarts))
        self.restarts.append(now)
        self.due, self.proc = now + delay, None
        return (
            logging.WARNING,
            f"{self.name} {why}; restart {len(self.restarts)}/{policy.max_restarts} in {delay:.1f} s",
        )
