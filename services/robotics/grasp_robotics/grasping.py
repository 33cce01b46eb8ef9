"""How each object is grasped, from the robot description alone.

The grasp geometry (heights, lift, tool yaw) that the sim's self-check (ground truth) and the
planner (vision) both use. Only the geometry is shared: their moves, settle loops and hold
times are their own.

Heights come from the finger length and the table, not from the object alone (fingers that
reach below the table top collide with it and the grasp fails).
"""

from __future__ import annotations

import math

from grasp_bus.messages import RobotDescription

APPROACH_Z = 0.16  # TCP height above the table before the vertical descent (fingers clear all)
GRASP_CLEARANCE = 0.003  # fingertips this far above the table top at the grasp
LIFT = 0.10  # vertical lift after closing
HOLD_S = 2.0  # hold time before judging a grasp
SUCCESS_RISE = 0.08  # the object centre must end this far above its rest height


def grasp_height(desc: RobotDescription) -> float:
    """TCP height at the grasp (mounted gripper): fingertips just above the table."""
    return float(desc.table_top_z + desc.mounted.tcp_to_fingertip + GRASP_CLEARANCE)


def lift_for_height(desc: RobotDescription, z: float) -> float:
    """Lift joint value that puts the TCP at height z."""
    return float((z - desc.geometry.tcp_z0) / desc.geometry.lift_sign)


def grasp_yaw(desc: RobotDescription, obj: str, obj_yaw: float) -> tuple[float, float]:
    """Tool yaw for grasping ``obj`` lying at ``obj_yaw`` and the yaw symmetry IK may use.

    A symmetry of 0 means any yaw works. 'two' pinches the parallelepiped across its short
    side (tool x along body y); 'three' puts finger 0 on the middle of a long face and fingers
    1, 2 on the opposite vertical edges. Cylinder and toroid (enclosed from outside) are
    rotationally symmetric.
    """
    if obj != "parallelepiped":
        return 0.0, 0.0
    gripper = desc.mounted
    if gripper.fingers == 2:
        return obj_yaw + math.pi / 2, math.pi
    a0 = math.radians(gripper.finger_angles_deg[0])
    return obj_yaw + math.pi / 2 - a0, math.pi / 3
