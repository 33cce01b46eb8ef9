"""What one pick carries from stage to stage, its timeouts, and how its failure reads."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from grasp_bus.messages import (
    Detection,
    ErrorInfo,
    Frame,
    GraspRequest,
    GraspResult,
    RobotDescription,
    RobotState,
)
from grasp_planner.trajectory import Limits
from grasp_robotics.kinematics import Scara


class Timeouts:
    """Per-call timeouts (s). A dead detector is noticed within ``detect``."""

    sim = 10.0
    detect = 3.0
    angle = 3.0
    motion_margin = 10.0
    gripper = 1.5  # sim seconds a gripper event may take (grasp_sim.control.GRIPPER_MAX_S)
    capture = 10.0


@dataclass
class PickRun:
    """Everything one pick has learned so far; each stage reads and extends it."""

    req: GraspRequest
    res: GraspResult = field(init=False)
    stage: str = ""
    detail: str = ""
    desc: RobotDescription | None = None
    state: RobotState | None = None
    kin: Scara | None = None
    limits: Limits | None = None
    dt: float = 0.01
    z_obj: float = 0.0
    q: np.ndarray | None = None
    frame: Frame | None = None
    target: Detection | None = None
    xy: np.ndarray | None = None
    yaw: float | None = None
    q_above: np.ndarray | None = None
    q_grasp: np.ndarray | None = None
    q_lift: np.ndarray | None = None
    plan_s: float = 0.0
    perception_s: float = 0.0

    def __post_init__(self) -> None:
        self.res = GraspResult(
            success=False, object=self.req.object, gripper=self.req.gripper or "?", stages=[]
        )


def error_info(stage: str, code: str, message: str, service: str) -> ErrorInfo:
    """The failure as the operator reads it: stage, then what happened to whom."""
    where = f"stage {stage}: " if stage else ""
    return ErrorInfo(code=code, message=f"{where}{message}", stage=stage, service=service)
