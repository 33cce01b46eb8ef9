"""Motions and what the sim reports of them.

The motion lease, trajectories, the gripper, stop, the joint trace and ground truth; the
lease check lives here because every motion (and a pick's owner) must pass it.
"""

from __future__ import annotations

import math

import msgspec

from grasp_bus.messages.audit import check_caller
from grasp_bus.messages.core import ARM_JOINT_NAMES, Message, _bad, _finite
from grasp_bus.messages.image import Frame

MAX_OWNERS = 4


def _lease_valid(owner: list[str], motion_id: str, heartbeat_timeout: float) -> None:
    """A motion must name its owners (liveliness keys) and the id its heartbeats carry."""
    if not owner:
        raise _bad(
            "a motion needs an owner: the liveliness keys of the caller (and of whoever it acts "
            "for), so the sim can stop the arm when they go (see grasp_runtime.motion)"
        )
    if len(owner) > MAX_OWNERS:
        raise _bad(f"a motion has at most {MAX_OWNERS} owners, got {len(owner)}")
    for k in owner:
        parts = k.split("/")
        if len(parts) != 5 or parts[0] != "grasp" or parts[3] != "alive" or "*" in k:
            raise _bad(
                f"owner {k!r} is not a liveliness key grasp/<service>/<version>/alive/<instance>"
            )
    if not 1 <= len(motion_id) <= 64:
        raise _bad("motion_id must be 1..64 characters (the id its heartbeats carry)")
    if not (math.isfinite(heartbeat_timeout) and 0.2 <= heartbeat_timeout <= 5.0):
        raise _bad(f"heartbeat_timeout must be in [0.2, 5] s, got {heartbeat_timeout}")


class Heartbeat(Message, kw_only=True, forbid_unknown_fields=True):
    """The motion owner's deadman pulse on grasp/sim/<version>/heartbeat while a motion runs."""

    motion_id: str
    stamp: float = 0.0


MAX_GRIPPER_EVENTS = 4


class GripperEvent(Message, kw_only=True, forbid_unknown_fields=True):
    """Open or close the gripper when a trajectory reaches point ``at``.

    The arm holds there until the fingers settle; ``at == len(points)`` acts after the last point.
    """

    at: int
    command: str

    def validate(self) -> None:
        if self.command not in ("open", "close"):
            raise _bad(f"gripper command {self.command!r} not one of open, close")


class ExecuteRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """A joint trajectory: ``points[i]`` is the arm setpoint at time ``i * dt``.

    One request may also move the gripper at given points (``gripper``) and render a frame
    once the arm has settled at the end (``capture``, an encoding): a compound motion costs
    one round trip instead of three.
    """

    points: list[list[float]]
    dt: float
    joints: list[str] = msgspec.field(default_factory=lambda: list(ARM_JOINT_NAMES))
    gripper: list[GripperEvent] = msgspec.field(default_factory=list)
    capture: str | None = None
    # The motion lease (see MotionLease): who owns the motion and how it proves it is still there.
    owner: list[str] = msgspec.field(default_factory=list)
    motion_id: str = ""
    heartbeat_timeout: float = 1.0

    def validate(self) -> None:
        if not self.points:
            raise _bad("trajectory has no points")
        if not (math.isfinite(self.dt) and 1e-4 <= self.dt <= 1.0):
            raise _bad(f"dt must be a finite number in [1e-4, 1] s, got {self.dt}")
        n = len(self.joints)
        for i, p in enumerate(self.points):
            if len(p) != n:
                raise _bad(
                    f"point {i} has {len(p)} values, expected {n} ({', '.join(self.joints)})"
                )
        _finite("trajectory", self.points)
        if len(self.gripper) > MAX_GRIPPER_EVENTS:
            raise _bad(f"at most {MAX_GRIPPER_EVENTS} gripper events, got {len(self.gripper)}")
        last = -1
        for ev in self.gripper:
            ev.validate()
            if not last <= ev.at <= len(self.points):
                raise _bad(
                    f"gripper event at point {ev.at}: events must be in order and within "
                    f"0..{len(self.points)} (the trajectory's points)"
                )
            last = ev.at
        if self.capture is not None and self.capture not in ("rgb8", "jpeg"):
            raise _bad(f"capture encoding {self.capture!r} not one of rgb8, jpeg")
        _lease_valid(self.owner, self.motion_id, self.heartbeat_timeout)


class GripperRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Open or close the gripper (a motion too: it carries the same lease as ExecuteRequest)."""

    command: str
    owner: list[str] = msgspec.field(default_factory=list)
    motion_id: str = ""
    heartbeat_timeout: float = 1.0

    def validate(self) -> None:
        if self.command not in ("open", "close"):
            raise _bad(f"gripper command {self.command!r} not one of open, close")
        _lease_valid(self.owner, self.motion_id, self.heartbeat_timeout)


class GripperReply(Message, kw_only=True, forbid_unknown_fields=True):
    """The gripper after the command settled."""

    command: str
    opening: float
    held: str | None = None


class ExecuteReply(Message, kw_only=True, forbid_unknown_fields=True):
    """How the arm tracked a trajectory (and what its gripper events and capture gave)."""

    samples: int
    sim_duration: float
    wall_duration: float
    final_q: list[float]
    max_tracking_error: list[float]
    held: str | None = None
    gripper: list[GripperReply] = msgspec.field(default_factory=list)
    frame: Frame | None = None


class TruthRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Ground truth, for evaluation only: a planner must not use it."""


class ObjectPose(Message, kw_only=True, forbid_unknown_fields=True):
    """Ground-truth pose of one object in the scene."""

    name: str
    kind: str  # class name or "distractor"
    position: list[float]
    yaw: float  # rad, about world z
    size: list[float]


class TruthReply(Message, kw_only=True, forbid_unknown_fields=True):
    """All scene objects with their true poses."""

    objects: list[ObjectPose]
    sim_time: float


class TraceRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """The arm's joint trace since a wall-clock time (evaluation: what the arm really did)."""

    since: float = 0.0  # time.time(); 0: everything kept (the last 60 s of motion)


class TraceReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Every control step of motion since ``since``: wall stamps and joint values."""

    instance: str
    stamps: list[float]
    q: list[list[float]]


class StopRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Stop any motion now and hold position."""

    caller: str = ""  # who asks, in the caller's own words, for the sim's audit (not checked)

    def validate(self) -> None:
        check_caller(self.caller)


class StopReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Acknowledges a stop."""

    stopped: bool
