"""The robot description: geometry measured from a compiled model, so it never drifts from it.

``analyse()`` gives the typed grasp_bus.messages.RobotDescription that ``World.description()``
returns and ``grasp/sim/<version>/robot`` carries, for one gripper model (kinematics, joint
limits, camera mount, gripper, objects); grasp_robotics.kinematics.Scara is built from it.
"""

from __future__ import annotations

import copy
import functools
import math

import msgspec
import mujoco
import numpy as np

from grasp_bus.messages import (
    CameraMount,
    GripperInfo,
    JointInfo,
    ObjectInfo,
    RobotDescription,
    ScaraGeometry,
)
from grasp_robotics.kinematics import Scara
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


def _joint_limits(m: mujoco.MjModel) -> list[JointInfo]:
    joints = []
    for n in ARM_JOINTS:
        j = m.joint(n)
        vmax, amax, jmax = MOTION_LIMITS[n]
        slide = j.type[0] == mujoco.mjtJoint.mjJNT_SLIDE
        joints.append(
            JointInfo(
                name=n,
                kind="slide" if slide else "hinge",
                lower=float(j.range[0]),
                upper=float(j.range[1]),
                max_velocity=vmax,
                max_acceleration=amax,
                max_jerk=jmax,
            )
        )
    return joints


def _gripper_info(
    m: mujoco.MjModel, d: mujoco.MjData, ids: ModelIds, g: str, tcp: np.ndarray
) -> tuple[GripperInfo, float]:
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
    info = GripperInfo(
        name=g,
        fingers=len(ids.fingers),
        finger_joints=list(ids.fingers),
        finger_angles_deg=finger_angles,
        finger_length=float(palm_z - tip_z),
        pad_height=pad_height,
        tcp_to_fingertip=float(tcp[2] - tip_z),
        min_opening=opening_from_q(g, base, ids.finger_range[:, 0]),
        max_opening=opening_from_q(g, base, ids.finger_range[:, 1]),
        max_squeeze_force=float(m.actuator_forcerange[ids.finger_act[0]][1]),
    )
    return info, base


def _objects() -> list[ObjectInfo]:
    return [
        ObjectInfo(
            name=n,
            size=list(OBJECT_SPECS[n].size),
            rest_z=OBJECT_SPECS[n].rest_z,
            mass=OBJECT_SPECS[n].mass,
            bounding_radius=OBJECT_SPECS[n].radius,
        )
        for n in OBJECT_CLASSES
    ]


def analyse(
    m: mujoco.MjModel, ids: ModelIds, g: str, control_dt: float, timestep: float
) -> tuple[RobotDescription, float]:
    """Description of gripper model ``g`` and its pad base.

    Its ``grippers`` holds this model's gripper alone and its ``observation_pose`` is empty:
    World fills both (describe(), with_observation_pose()).
    """
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    arm = _arm_geometry(m, d, ids)
    anchors, tcp, cam_off = arm["anchors"], arm["tcp"], arm["cam_off"]
    gripper, pad_base = _gripper_info(m, d, ids, g, tcp)
    desc = RobotDescription(
        joints=_joint_limits(m),
        control_dt=control_dt,
        timestep=timestep,
        geometry=ScaraGeometry(
            l1=arm["l1"],
            l2=arm["l2"],
            base_xy=[float(anchors["shoulder"][0]), float(anchors["shoulder"][1])],
            shoulder_z=float(anchors["shoulder"][2]),
            tcp_z0=float(tcp[2]),
            lift_sign=arm["lift_sign"],
            yaw_offset=float(arm["yaw_offset"]),
        ),
        gripper=g,
        grippers=[gripper],
        camera_mount=CameraMount(
            name=CAMERA,
            offset_tool=[float(v) for v in cam_off],
            fovy_deg=float(m.cam_fovy[ids.cam]),
            width=IMAGE_SIZE[0],
            height=IMAGE_SIZE[1],
        ),
        table_top_z=TABLE_TOP_Z,
        workspace=list(WORKSPACE),
        objects=_objects(),
        distractors=list(DISTRACTORS),
        observation_pose=[],
    )
    return desc, pad_base


def observation_pose(desc: RobotDescription, kin: Scara) -> np.ndarray:
    """Arm q from which gripper_cam sees the whole workspace from above (tool yaw 0)."""
    xmin, xmax, ymin, ymax = WORKSPACE
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    off = np.array(desc.camera_mount.offset_tool[:2])  # tool yaw 0: tool frame = world
    x, y = centre - off
    return kin.ik(float(x), float(y), OBSERVATION_Z, 0.0, elbow="right")


def with_observation_pose(desc: RobotDescription, q_obs: np.ndarray) -> RobotDescription:
    """``desc`` with its observation pose set."""
    return msgspec.structs.replace(desc, observation_pose=[float(v) for v in q_obs])


def describe(descs: dict[str, RobotDescription], gripper: str) -> RobotDescription:
    """The published description with ``gripper`` mounted (a deep copy, every gripper listed)."""
    desc = copy.deepcopy(descs[gripper])
    desc.grippers = [copy.deepcopy(descs[g].gripper_info(g)) for g in GRIPPERS]
    return desc


@functools.cache
def reference_kinematics() -> Scara:
    """The arm's kinematics from a freshly compiled two-finger model (the same for both)."""
    m = compile_model("two", 0.002)
    desc, _ = analyse(m, ModelIds(m, "two"), "two", 0.01, 0.002)
    return Scara.from_description(desc)
