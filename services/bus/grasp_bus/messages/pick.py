"""The planner's pick: the request, its progress and its stage-by-stage result."""

from __future__ import annotations

import math

import msgspec

from grasp_bus.messages.core import GRIPPER_NAMES, OBJECT_NAMES, Message, _bad
from grasp_bus.messages.motion import _lease_valid


class GraspRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Pick the named object; ``gripper`` set to another tool rebuilds the scene with it."""

    object: str
    gripper: str | None = None
    place_back: bool = True  # put the object down again after verifying the hold
    refine: bool = True  # look again from above the object before descending
    hold_s: float = 1.0  # how long the lifted object must stay held
    owner: str = ""  # the requester's liveliness key: the arm stops when it goes

    def validate(self) -> None:
        if self.owner:
            _lease_valid([self.owner], "grasp", 1.0)
        if self.object not in OBJECT_NAMES:
            raise _bad(f"unknown object {self.object!r} (known: {', '.join(OBJECT_NAMES)})")
        if self.gripper is not None and self.gripper not in GRIPPER_NAMES:
            raise _bad(f"unknown gripper {self.gripper!r} (known: {', '.join(GRIPPER_NAMES)})")
        if not (math.isfinite(self.hold_s) and 0.0 <= self.hold_s <= 30.0):
            raise _bad(f"hold_s must be in [0, 30] s, got {self.hold_s}")


class Stage(Message, kw_only=True, forbid_unknown_fields=True):
    """One step of a pick and how long it took."""

    name: str
    duration_s: float
    ok: bool
    detail: str = ""


class PickProgress(Message, kw_only=True, forbid_unknown_fields=True):
    """A stage of the pick running now, as it starts and as it ends (grasp/planner/<version>/progress)."""

    object: str
    stage: str
    event: str  # "start" | "end"
    ok: bool = True
    duration_s: float = 0.0
    detail: str = ""
    stamp: float = 0.0


class ErrorInfo(Message, kw_only=True, forbid_unknown_fields=True):
    """Why a pick failed (the same code set as error replies), where, and who was at fault."""

    code: str
    message: str
    stage: str = ""  # the stage that failed
    service: str = ""  # the service at fault (grasp-sim, grasp-detector, ...), if one was


class GraspResult(Message, kw_only=True, forbid_unknown_fields=True):
    """The outcome of a pick, stage by stage."""

    success: bool
    object: str
    gripper: str
    stages: list[Stage]
    error: ErrorInfo | None = None
    position: list[float] | None = None  # estimated object position (world, m)
    yaw_deg: float | None = None  # estimated object yaw (parallelepiped), world frame
    held: str | None = None
    cycle_s: float = 0.0  # wall time of the whole pick
    compute_ms: float = 0.0  # planning + perception (detect/angle calls) wall time
    plan_ms: float = 0.0  # IK and Ruckig alone
    models: dict[str, str] = msgspec.field(default_factory=dict)
    bus: dict[str, int] = msgspec.field(default_factory=dict)  # calls, bytes_out, bytes_in
