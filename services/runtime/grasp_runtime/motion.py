"""Motions with a lease: the arm never outlives the request that moves it.

Every execute and gripper request names its owners (liveliness keys: the caller's own, and
the requester's it acts for) and a motion id; while the call is pending the caller publishes
a heartbeat with that id every 0.1 s on ``grasp/sim/v3/heartbeat``. The sim holds the arm
still, and says why, as soon as any of these fails: an owner's token vanishes, no heartbeat
for ``heartbeat_timeout`` s (a frozen owner, a cut link, a dead router), the motion's deadline
(its duration plus a margin) passes, or a real-time motion falls behind its schedule (the
sim itself was stalled). This is the execution-duration monitor of MoveIt and the command
timeout of ros2_control, on the bus; a lost ``stop`` no longer matters.

One arm: a caller bound to one sim instance (``instance=``, the planner for a whole pick)
sends its motions to that instance's own key only. Heartbeats stay on the shared key and
name only the motion id, which no other sim has been sent: every other sim ignores them.
"""

from __future__ import annotations

import contextlib
import threading
import time
import uuid
from typing import TypeVar

import msgspec
import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    ExecuteReply,
    ExecuteRequest,
    GripperReply,
    GripperRequest,
    Heartbeat,
)
from grasp_runtime import publish
from grasp_runtime.client import call

T = TypeVar("T", bound=msgspec.Struct)

HEARTBEAT_PERIOD = 0.1
HEARTBEAT_TIMEOUT = 1.0


class MotionCaller:
    """Sends leased motions to the sim on behalf of ``owner`` (this process's token key)."""

    def __init__(self, session: zenoh.Session, owner: str) -> None:
        self.session = session
        self.owner = owner
        self._pub = session.declare_publisher(
            keys.SIM_HEARTBEAT,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )

    def _run(
        self,
        resource: str,
        req: ExecuteRequest | GripperRequest,
        reply_type: type[T],
        timeout: float,
        on_behalf_of: list[str],
        instance: str | None = None,
    ) -> T:
        req.owner = [self.owner, *[o for o in on_behalf_of if o]]
        req.motion_id = uuid.uuid4().hex[:16]
        req.heartbeat_timeout = HEARTBEAT_TIMEOUT
        done = threading.Event()
        beat = Heartbeat(motion_id=req.motion_id)

        def pulse() -> None:
            while not done.is_set():
                with contextlib.suppress(zenoh.ZError):  # closing: the sim stops on its own
                    publish.put(self._pub, beat)
                done.wait(HEARTBEAT_PERIOD)

        thread = threading.Thread(target=pulse, name=f"heartbeat-{resource}", daemon=True)
        thread.start()
        try:
            return call(
                self.session,
                keys.key("sim", resource),
                req,
                reply_type,
                timeout,
                retry=False,
                instance=instance,
            )
        finally:
            done.set()
            thread.join(timeout=1.0)

    def execute(
        self,
        req: ExecuteRequest,
        timeout: float,
        on_behalf_of: list[str] | None = None,
        instance: str | None = None,
    ) -> ExecuteReply:
        """Run a trajectory under the lease (on sim ``instance`` only, if given)."""
        return self._run("execute", req, ExecuteReply, timeout, on_behalf_of or [], instance)

    def gripper(
        self,
        req: GripperRequest,
        timeout: float,
        on_behalf_of: list[str] | None = None,
        instance: str | None = None,
    ) -> GripperReply:
        """Open or close the gripper under the lease (on sim ``instance`` only, if given)."""
        return self._run("gripper", req, GripperReply, timeout, on_behalf_of or [], instance)

    def close(self) -> None:
        """Withdraw the heartbeat publisher."""
        self._pub.undeclare()


class Lease:
    """The sim's side of one motion: every reason to stop it, checked once per control step."""

    LAG_LIMIT = 1.0  # s a real-time motion may fall behind its schedule

    def __init__(
        self,
        owners: list[str],
        motion_id: str,
        heartbeat_timeout: float,
        duration: float,
        margin: float = 1.0,
    ) -> None:
        self.owners = list(owners)
        self.motion_id = motion_id
        self.heartbeat_timeout = heartbeat_timeout
        self.started = time.monotonic()
        self.deadline = self.started + duration * 1.1 + margin
        self.last_beat = self.started  # the request itself counts as the first beat
        self.reason: str | None = None
        self._lock = threading.Lock()

    def beat(self) -> None:
        """A heartbeat for this motion arrived."""
        self.last_beat = time.monotonic()

    def owner_gone(self, token: str) -> None:
        """A liveliness token went; stop if it was one of the owners."""
        if token in self.owners:
            self.fail(f"its owner {token} went away (liveliness token withdrawn)")

    def fail(self, reason: str) -> None:
        """Stop the motion at the next control step, for ``reason`` (the first one wins)."""
        with self._lock:
            if self.reason is None:
                self.reason = reason

    def check(self, behind_s: float = 0.0) -> str | None:
        """Why the motion must stop now, or None to go on."""
        now = time.monotonic()
        if self.reason is None:
            quiet = now - self.last_beat
            if quiet > self.heartbeat_timeout:
                self.fail(f"no heartbeat from its owner for {quiet:.2f} s")
            elif now > self.deadline:
                self.fail(
                    f"its deadline passed ({now - self.started:.2f} s after it began, "
                    f"{self.deadline - self.started:.2f} s allowed)"
                )
            elif behind_s > self.LAG_LIMIT:
                self.fail(f"it fell {behind_s:.2f} s behind its schedule (the sim was stalled)")
        return self.reason
