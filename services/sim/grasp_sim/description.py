"""The robot description: geometry measured from a compiled model, so it never drifts from it.

``analyse()`` gives what ``World.description()`` publishes on ``grasp/sim/v1/robot`` for one
gripper model (kinematics, joint limits, camera, gripper, objects); grasp_bus.kinematics.Scara
is built from it.
"""

from __future__ import annotations

import copy
import functools
import math

import mujoco
import numpy as np

from grasp_bus.kinematics import Scara
from grasp_sim.catalogue import (
    ARM_JOINTS,
    CAMERA,
    DISTRACTORS,
    GRIPPERS,
    IMAGE_SIZE,
    MOTION_LIMITS,
    OBJECT_CLASSES,
    OBJECT_SPECS,
    OBSERVATION_Z,
    TABLE_TOP_Z,
    WORKSPACE,
)
from grasp_sim.model import ModelIds, compile_model

_SIZE_CONVENTION = {
    "cylinder": "radius, height",
    "parallelepiped": "lx, ly, lz (full edges, lx along body x)",
    "toroid": "major radius, minor radius (lies flat)",
    "distractor": "bounding box full extents dx, dy, dz",
}


def opening_from_q(gripper: str, pad_base: float, q: np.ndarray) -> float:
    """Gripper opening at finger joints q: gap between pads ('two'), 2 x mean pad radius."""
    q = np.asarray(q, dtype=float)
    if gripper == "two":
        return float(2 * pad_base + q[0] + q[1])
    return float(2 * (pad_base + np.mean(q)))


def _arm_geometry(m: mujoco.MjModel, d: mujoco.MjData, ids: ModelIds) -> dict:
    """Link lengths, base, TCP, yaw offset and camera offset at q = 0 (d after mj_forward)."""
    anchors = {n: d.joint(n).xanchor.copy() for n in ARM_JOINTS}
    tcp = d.site_xpos[ids.tcp].copy()
    tool = d.site_xmat[ids.tcp].reshape(3, 3).copy()
    return {
        "anchors": anchors,
        "tcp": tcp,
        "yaw_offset": math.atan2(tool[1, 0], tool[0, 0]),  # all arm joints are 0 here
        "l1": float(np.linalg.norm(anchors["elbow"][:2] - anchors["shoulder"][:2])),
        "l2": float(np.linalg.norm(tcp[:2] - anchors["elbow"][:2])),
        "lift_sign": float(np.sign(d.joint("lift").xaxis[2])),
        "cam_off": tool.T @ (d.cam_xpos[ids.cam] - tcp),
    }


def _joint_limits(m: mujoco.MjModel) -> list[dict]:
    joints = []
    for n in ARM_JOINTS:
        j = m.joint(n)
        vmax, amax, jmax = MOTION_LIMITS[n]
        slide = j.type[0] == mujoco.mjtJoint.mjJNT_SLIDE
        joints.append(
            {
                "name": n,
                "type": "slide" if slide else "hinge",
                "unit": "m" if slide else "rad",
                "lower": float(j.range[0]),
                "upper": float(j.range[1]),
                "max_velocity": vmax,
                "max_acceleration": amax,
                "max_jerk": jmax,
            }
        )
    return joints


def _gripper_params(
    m: mujoco.MjModel, d: mujoco.MjData, ids: ModelIds, g: str, tcp: np.ndarray
) -> tuple[dict, float]:
    """The gripper's description and its pad base (pad face distance from the axis at q = 0)."""
    pad_z = []
    pad_r = []
    for gid in ids.pad_geoms:
        size = m.geom_size[gid]
        pad_z.append(d.geom_xpos[gid][2] - size[2])
        pad_r.append(np.linalg.norm(d.geom_xpos[gid][:2] - tcp[:2]) - size[0])
    pad_height = float(2 * m.geom_size[ids.pad_geoms[0]][2])
    palm_z = d.xpos[m.body(ids.fingers[0]).id][2]  # finger bodies start at the palm bottom
    tip_z = float(min(pad_z))
    base = float(np.mean(pad_r))
    finger_angles = []
    for fname in ids.fingers:
        ax = d.joint(fname).xaxis  # opening direction in world = tool frame here
        finger_angles.append(math.degrees(math.atan2(ax[1], ax[0])))
    params = {
        "name": g,
        "fingers": len(ids.fingers),
        "finger_joints": list(ids.fingers),
        "finger_angles_deg": finger_angles,
        "closing": "along tool x" if g == "two" else "radial, 120 deg apart",
        "finger_length": float(palm_z - tip_z),
        "pad_height": pad_height,
        "tcp_to_fingertip": float(tcp[2] - tip_z),
        "max_opening": opening_from_q(g, base, ids.finger_range[:, 1]),
        "min_opening": opening_from_q(g, base, ids.finger_range[:, 0]),
        "opening_definition": "gap between pads" if g == "two" else "2 x mean pad radius",
        "max_squeeze_force": float(m.actuator_forcerange[ids.finger_act[0]][1]),
    }
    return params, base


def _camera(cam_off: np.ndarray, fovy: float) -> dict:
    return {
        "name": CAMERA,
        "offset_tool": [float(v) for v in cam_off],
        "fovy_deg": fovy,
        "image_size": list(IMAGE_SIZE),
        "axes": "camera x = tool x, camera y = tool y, looks along -z (down)",
        "pixels": "u = cx + fx*X/-Z right, v = cy - fy*Y/-Z down, cx = w/2, cy = h/2",
    }


def _objects() -> dict:
    return {
        n: {
            "kind": OBJECT_SPECS[n].kind,
            "size": list(OBJECT_SPECS[n].size),
            "rest_z": OBJECT_SPECS[n].rest_z,
            "mass": OBJECT_SPECS[n].mass,
            "bounding_radius": OBJECT_SPECS[n].radius,
        }
        for n in OBJECT_CLASSES
    }


def analyse(
    m: mujoco.MjModel, ids: ModelIds, g: str, control_dt: float, timestep: float
) -> tuple[dict, float]:
    """Description of gripper model ``g`` (without observation_pose) and its pad base."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    arm = _arm_geometry(m, d, ids)
    anchors, tcp, cam_off = arm["anchors"], arm["tcp"], arm["cam_off"]
    gripper_desc, pad_base = _gripper_params(m, d, ids, g, tcp)
    fovy = float(m.cam_fovy[ids.cam])
    desc = {
        "schema": "zgrasp.world/1",
        "robot": "RRP SCARA with wrist roll",
        "joint_names": list(ARM_JOINTS),
        "joints": _joint_limits(m),
        "l1": arm["l1"],
        "l2": arm["l2"],
        "base_xy": [float(anchors["shoulder"][0]), float(anchors["shoulder"][1])],
        "shoulder_z": float(anchors["shoulder"][2]),
        "tcp_z0": float(tcp[2]),
        "lift_sign": arm["lift_sign"],
        "tcp_z_relation": "tcp_z = tcp_z0 + lift_sign * lift",
        "yaw_offset": float(arm["yaw_offset"]),
        "yaw_relation": "tool_yaw = shoulder + elbow + wrist + yaw_offset",
        "elbow_convention": "right: elbow >= 0, left: elbow <= 0",
        "tool_frame": "x = finger closing axis ('two'), z up; TCP between pad centres",
        "camera": _camera(cam_off, fovy),
        "camera_offset_tool": [float(v) for v in cam_off],
        "camera_fovy_deg": fovy,
        "image_size": list(IMAGE_SIZE),
        "control_dt": control_dt,
        "timestep": timestep,
        "table_top_z": TABLE_TOP_Z,
        "workspace": list(WORKSPACE),
        "gripper": g,
        **{k: v for k, v in gripper_desc.items() if k not in ("name",)},
        "objects": _objects(),
        "object_size_convention": dict(_SIZE_CONVENTION),
        "distractors": list(DISTRACTORS),
        "object_classes": list(OBJECT_CLASSES),
        "grippers_available": list(GRIPPERS),
        "gripper_params": gripper_desc,
    }
    return desc, pad_base


def observation_pose(desc: dict, kin: Scara) -> np.ndarray:
    """Arm q from which gripper_cam sees the whole workspace from above (tool yaw 0)."""
    xmin, xmax, ymin, ymax = WORKSPACE
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    off = np.array(desc["camera_offset_tool"][:2])  # tool yaw 0: tool frame = world
    x, y = centre - off
    return kin.ik(float(x), float(y), OBSERVATION_Z, 0.0, elbow="right")


def describe(descs: dict[str, dict], gripper: str) -> dict:
    """The published description with ``gripper`` mounted (a deep copy, JSON-able)."""
    desc = copy.deepcopy(descs[gripper])
    desc["grippers"] = {g: copy.deepcopy(descs[g]["gripper_params"]) for g in GRIPPERS}
    return desc


@functools.cache
def reference_kinematics() -> Scara:
    """The arm's kinematics from a freshly compiled two-finger model (the same for both)."""
    m = compile_model("two", 0.002)
    desc, _ = analyse(m, ModelIds(m, "two"), "two", 0.01, 0.002)
    return Scara.from_description(desc)
