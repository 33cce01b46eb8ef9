"""The pick's decisions, free of the bus: which detection, where it is, which arm poses.

Each is a pure function of the robot description, the detections and the camera, so they are
unit-tested without a router (tests/test_decisions.py); grasp_planner.pick only calls them.
"""

from __future__ import annotations

import math

import numpy as np

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import SCORE_THRESHOLD, CameraModel, Detection, RobotDescription
from grasp_planner.camera import image_angle_to_yaw, pixel_to_plane
from grasp_robotics.grasping import APPROACH_Z, LIFT, grasp_height, grasp_yaw, lift_for_height
from grasp_robotics.kinematics import Scara

REFINE_Z = 0.26  # TCP height of the second look, camera straight above the object
MIN_SCORE = SCORE_THRESHOLD  # a detection counts from the contract's score threshold


def choose(
    dets: list[Detection],
    name: str,
    near: tuple[float, float] | None = None,
    min_score: float = MIN_SCORE,
) -> Detection:
    """The detection to pick: the best-scoring ``name``, or the one nearest ``near`` (pixels).

    NOT_FOUND, naming what the detector did see, when there is none at ``min_score``.
    """
    cands = [d for d in dets if d.label == name and d.score >= min_score]
    if not cands:
        seen = ", ".join(f"{d.label} {d.score:.2f}" for d in dets) or "nothing"
        raise BusError(ErrorCode.NOT_FOUND, f"no {name} in view (the detector saw: {seen})")
    if near is None:
        return max(cands, key=lambda d: d.score)

    def dist(d: Detection) -> float:
        return math.hypot((d.box[0] + d.box[2]) / 2 - near[0], (d.box[1] + d.box[3]) / 2 - near[1])

    return min(cands, key=dist)


def box_on_table(camera: CameraModel, det: Detection, z_obj: float) -> np.ndarray:
    """The (x, y) on the plane at the object's centre height under the box centre."""
    u, v = (det.box[0] + det.box[2]) / 2, (det.box[1] + det.box[3]) / 2
    return pixel_to_plane(camera, u, v, z_obj)[:2]


def world_yaw(camera: CameraModel, image_angle_deg: float) -> float:
    """The object's yaw in the world from its angle in the image."""
    return image_angle_to_yaw(camera, image_angle_deg)


def above_pose(
    kin: Scara,
    desc: RobotDescription,
    name: str,
    xy: np.ndarray,
    yaw: float | None,
    q_ref: np.ndarray,
) -> np.ndarray:
    """Arm pose above the object, checked to reach the grasp height too; OUT_OF_LIMITS if not."""
    tool_yaw, sym = grasp_yaw(desc, name, yaw or 0.0)
    x, y = float(xy[0]), float(xy[1])
    try:
        q_above = kin.ik(x, y, APPROACH_Z, tool_yaw, yaw_symmetry=sym, q_ref=q_ref)
        kin.ik(x, y, grasp_height(desc), tool_yaw, yaw_symmetry=sym, q_ref=q_above)
    except ValueError as err:
        raise BusError(
            ErrorCode.OUT_OF_LIMITS, f"the {name} at ({x:.3f}, {y:.3f}) m is out of reach: {err}"
        ) from None
    return q_above


def camera_over(
    kin: Scara, desc: RobotDescription, xy, z: float, yaw: float, q_ref: np.ndarray
) -> np.ndarray | None:
    """Arm pose with the camera straight above ``xy``, TCP at ``z``, tool yaw ``yaw``."""
    off = np.asarray(desc.camera_mount.offset_tool, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    tcp = np.asarray(xy, dtype=float) - np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
    try:
        return kin.ik(float(tcp[0]), float(tcp[1]), z, yaw, yaw_symmetry=2 * math.pi, q_ref=q_ref)
    except ValueError:
        return None


def look_pose(
    kin: Scara, desc: RobotDescription, xy: np.ndarray, q_above: np.ndarray
) -> np.ndarray | None:
    """Arm pose with the camera straight above xy at REFINE_Z, tool yaw as for the grasp."""
    _, _, _, yaw = kin.fk(q_above)
    return camera_over(kin, desc, xy, REFINE_Z, yaw, q_above)


def grasp_and_lift(desc: RobotDescription, q_above: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grasp pose (fingertips just above the table) and the lifted pose, below q_above."""
    q_grasp = np.asarray(q_above, dtype=float).copy()
    q_grasp[2] = lift_for_height(desc, grasp_height(desc))
    q_lift = q_grasp.copy()
    q_lift[2] = lift_for_height(desc, grasp_height(desc) + LIFT)
    return q_grasp, q_lift
