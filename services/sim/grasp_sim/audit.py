"""What the sim's audit says of each request that moves the arm or changes the scene.

The entries themselves are grasp_runtime.audit's; this module only words them: a motion's
caller is its owners' liveliness keys (which the sim checks are alive before it moves), a
reset's or stop's is the request's own ``caller`` (unchecked: the caller's word).
"""

from __future__ import annotations

from grasp_bus.messages import ExecuteRequest, GripperRequest, ResetRequest, StopRequest


def _named(caller: str) -> list[str]:
    return [caller] if caller else []


def execute(req: ExecuteRequest) -> tuple[str, list[str]]:
    """An execute: its length, gripper events, capture and motion id; its owners."""
    detail = f"{len(req.points)} points over {len(req.points) * req.dt:.2f} s"
    if req.gripper:
        detail += ", gripper " + ", ".join(f"{ev.command} at {ev.at}" for ev in req.gripper)
    if req.capture:
        detail += f", capture {req.capture}"
    return f"{detail} (motion {req.motion_id})", list(req.owner)


def gripper(req: GripperRequest) -> tuple[str, list[str]]:
    """A gripper command and its motion id; its owners."""
    return f"{req.command} (motion {req.motion_id})", list(req.owner)


def stop(req: StopRequest) -> tuple[str, list[str]]:
    """A stop; whoever it says it is."""
    return "stop and hold", _named(req.caller)


def reset(req: ResetRequest) -> tuple[str, list[str]]:
    """A reset's seed and what it asked for; whoever it says it is."""
    parts = [f"seed {req.seed}"]
    if req.gripper:
        parts.append(f"gripper {req.gripper}")
    if req.objects:
        parts.append("objects " + ", ".join(req.objects))
    if req.distractors:
        parts.append(f"{req.distractors} distractors")
    if req.poses:
        parts.append("poses for " + ", ".join(sorted(req.poses)))
    return ", ".join(parts), _named(req.caller)
