"""The simulator's robot: its description, its state and the scene it builds."""

from __future__ import annotations

from grasp_bus.messages.audit import check_caller
from grasp_bus.messages.core import (
    ARM_JOINT_NAMES,
    GRIPPER_NAMES,
    MAX_DISTRACTORS,
    OBJECT_NAMES,
    Message,
    _bad,
)
from grasp_bus.messages.image import CameraModel


class JointInfo(Message, kw_only=True, forbid_unknown_fields=True):
    """One joint with the limits a planner must respect (SI units: rad or m, per second)."""

    name: str
    kind: str  # "hinge" | "slide"
    lower: float
    upper: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float


class ScaraGeometry(Message, kw_only=True, forbid_unknown_fields=True):
    """The arm's kinematics, measured at q = 0 (grasp_robotics.kinematics states the conventions).

    x = bx + l1 cos(q1) + l2 cos(q1 + q2), tcp_z = tcp_z0 + lift_sign * lift,
    tool_yaw = shoulder + elbow + wrist + yaw_offset; elbow "right": elbow >= 0.
    """

    l1: float  # shoulder to elbow axis, m
    l2: float  # elbow axis to TCP, m
    base_xy: list[float]  # shoulder axis in the world plane
    shoulder_z: float
    tcp_z0: float  # TCP height at lift = 0
    lift_sign: float  # +1 or -1: which way a positive lift moves the TCP
    yaw_offset: float

    def validate(self) -> None:
        if len(self.base_xy) != 2:
            raise _bad("base_xy needs 2 values")
        if self.l1 <= 0 or self.l2 <= 0 or self.lift_sign not in (-1.0, 1.0):
            raise _bad("link lengths must be positive and lift_sign +1 or -1")


class GripperInfo(Message, kw_only=True, forbid_unknown_fields=True):
    """One gripper model, as measured from the sim's compiled model.

    'two' closes along tool x and its opening is the gap between pads; 'three' closes
    radially, 120 deg apart, and its opening is 2 x the mean pad radius.
    """

    name: str
    fingers: int
    finger_joints: list[str]
    finger_angles_deg: list[float]  # each finger's opening direction in the tool frame
    finger_length: float
    pad_height: float
    tcp_to_fingertip: float
    min_opening: float
    max_opening: float
    max_squeeze_force: float

    def validate(self) -> None:
        if self.name not in GRIPPER_NAMES:
            raise _bad(f"unknown gripper {self.name!r} (known: {', '.join(GRIPPER_NAMES)})")
        if not (len(self.finger_joints) == len(self.finger_angles_deg) == self.fingers):
            raise _bad(
                f"gripper {self.name!r}: finger joints and angles must number {self.fingers}"
            )


class CameraMount(Message, kw_only=True, forbid_unknown_fields=True):
    """The wrist camera: fixed to the tool, x = tool x, y = tool y, looking along -z (down)."""

    name: str
    offset_tool: list[float]  # camera position in the tool frame, m
    fovy_deg: float
    width: int  # the sim's native image size
    height: int

    def validate(self) -> None:
        if len(self.offset_tool) != 3:
            raise _bad("camera offset_tool needs 3 values")


class ObjectInfo(Message, kw_only=True, forbid_unknown_fields=True):
    """One graspable object of the sim's catalogue.

    ``size``: cylinder radius, height; parallelepiped full edges lx, ly, lz (lx along body x);
    toroid major, minor radius (lies flat).
    """

    name: str
    size: list[float]
    rest_z: float  # body origin height when resting on the table
    mass: float
    bounding_radius: float  # bounding circle in the table plane

    def validate(self) -> None:
        if self.name not in OBJECT_NAMES:
            raise _bad(f"unknown object {self.name!r} (known: {', '.join(OBJECT_NAMES)})")


class RobotDescription(Message, kw_only=True, forbid_unknown_fields=True):
    """The robot as the sim built it, so no other service hard-codes link lengths or limits."""

    joints: list[JointInfo]  # in ARM_JOINT_NAMES order
    control_dt: float
    timestep: float
    geometry: ScaraGeometry
    gripper: str  # the one mounted now
    grippers: list[GripperInfo]  # every model the sim can mount, the mounted one among them
    camera_mount: CameraMount
    table_top_z: float
    workspace: list[float]  # xmin, xmax, ymin, ymax of object centres
    objects: list[ObjectInfo]  # one per OBJECT_NAMES
    distractors: list[str]  # names of the unknown objects a scene may hold
    observation_pose: list[float]  # arm q from which the camera sees the whole workspace
    camera: CameraModel | None = None  # the live camera when the sim answered (bus replies)

    @property
    def mounted(self) -> GripperInfo:
        """The gripper mounted now."""
        return self.gripper_info(self.gripper)

    def gripper_info(self, name: str) -> GripperInfo:
        for g in self.grippers:
            if g.name == name:
                return g
        raise KeyError(name)

    def object(self, name: str) -> ObjectInfo:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)

    def validate(self) -> None:
        if tuple(j.name for j in self.joints) != ARM_JOINT_NAMES:
            raise _bad(f"joints must be {', '.join(ARM_JOINT_NAMES)} in that order")
        if len(self.observation_pose) != len(ARM_JOINT_NAMES) or len(self.workspace) != 4:
            raise _bad("observation_pose needs 4 values and workspace 4")
        self.geometry.validate()
        self.camera_mount.validate()
        for g in self.grippers:
            g.validate()
        for o in self.objects:
            o.validate()
        if sorted(g.name for g in self.grippers) != sorted(GRIPPER_NAMES):
            raise _bad(f"grippers must describe {', '.join(GRIPPER_NAMES)}")
        if sorted(o.name for o in self.objects) != sorted(OBJECT_NAMES):
            raise _bad(f"objects must describe {', '.join(OBJECT_NAMES)}")
        if self.gripper not in GRIPPER_NAMES:
            raise _bad(f"unknown gripper {self.gripper!r} (known: {', '.join(GRIPPER_NAMES)})")
        if self.camera is not None:
            self.camera.validate()


class RobotState(Message, kw_only=True, forbid_unknown_fields=True):
    """Published robot state."""

    stamp: float
    sim_time: float
    joints: list[str]
    q: list[float]
    qd: list[float]
    gripper: str
    gripper_opening: float
    held: str | None = None
    busy: bool = False
    instance: str = ""  # the sim instance that published it (a restarted sim is a new one)
    fault: str = ""  # why the last motion was stopped, if it was
    scene_seed: int = -1  # the seed of the scene now built
    gripper_command: str = ""  # the fingers' last command: open, close or hold ("" before any)
    description_hash: str = ""  # content hash of the RobotDescription: a caller's cache key


class StateRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """The robot's state now (a few hundred bytes; no frame is rendered for it)."""


class ResetRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """A new scene from a seed; ``None`` fields are drawn from the seed."""

    seed: int
    gripper: str | None = None
    objects: list[str] | None = None
    distractors: int = 0
    poses: dict[str, list[float]] | None = None  # name -> (x, y, yaw) instead of the drawn pose
    caller: str = ""  # who asks, in the caller's own words, for the sim's audit (not checked)

    def validate(self) -> None:
        check_caller(self.caller)
        if self.gripper is not None and self.gripper not in GRIPPER_NAMES:
            raise _bad(f"unknown gripper {self.gripper!r} (known: {', '.join(GRIPPER_NAMES)})")
        for name in self.objects or []:
            if name not in OBJECT_NAMES:
                raise _bad(f"unknown object {name!r} (known: {', '.join(OBJECT_NAMES)})")
        if not 0 <= self.distractors <= MAX_DISTRACTORS:
            raise _bad(f"distractors must be in 0..{MAX_DISTRACTORS}, got {self.distractors}")
        if self.seed < 0 or self.seed >= 2**63:
            raise _bad(f"seed must be in 0..2**63-1, got {self.seed}")


class SceneReply(Message, kw_only=True, forbid_unknown_fields=True):
    """What a reset built."""

    seed: int
    gripper: str
    objects: list[str]
    distractors: list[str]


class CaptureRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Render a frame now (independent of the stream rate)."""

    encoding: str = "rgb8"

    def validate(self) -> None:
        if self.encoding not in ("rgb8", "jpeg"):
            raise _bad(f"capture encoding {self.encoding!r} not one of rgb8, jpeg")
