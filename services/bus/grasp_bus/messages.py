"""Typed messages, defined once, encoded as msgpack.

Decoding checks types and field names, then each message's ``validate()`` checks what types
cannot (image byte counts, finite numbers), so a bad payload becomes a clear error reply.
New fields get defaults; a breaking change is a new key version (see grasp_bus.keys).
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import msgspec
import numpy as np

from grasp_bus.errors import BusError, ErrorCode

T = TypeVar("T", bound=msgspec.Struct)

# The names of the objects a pick can ask for and of the grippers the sim can mount, defined
# once: the sim's catalogue, the CLI's choices, the detector's classes, the dataset's categories
# and every validate() derive from these.
OBJECT_NAMES = ("cylinder", "parallelepiped", "toroid")
GRIPPER_NAMES = ("two", "three")
ARM_JOINT_NAMES = ("shoulder", "elbow", "lift", "wrist")  # joint order everywhere

ENCODINGS = ("rgb8", "mono8", "jpeg")
MAX_DISTRACTORS = 5  # unknown objects a scene may hold (the sim's catalogue has this many)
MAX_IMAGE_SIDE = 4096


class Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every bus message: unknown fields are rejected, not silently dropped."""

    def validate(self) -> None:
        """Check invariants the type system cannot express; raise BusError(BAD_REQUEST)."""


def _bad(msg: str) -> BusError:
    return BusError(ErrorCode.BAD_REQUEST, msg)


def _finite(name: str, values: Any) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise _bad(f"{name} contains NaN or infinity")


def _nonfinite_path(value: Any, path: str) -> str | None:
    """The path of the first NaN or infinity anywhere in a decoded message, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else path
    if isinstance(value, msgspec.Struct):
        for name in value.__struct_fields__:
            bad = _nonfinite_path(getattr(value, name), f"{path}.{name}")
            if bad:
                return bad
        return None
    if isinstance(value, dict):
        for k, v in value.items():
            bad = _nonfinite_path(v, f"{path}[{k!r}]")
            if bad:
                return bad
        return None
    if isinstance(value, list) and value:
        if isinstance(value[0], (float, int)) or (
            isinstance(value[0], list) and value[0] and isinstance(value[0][0], (float, int))
        ):
            try:  # numeric arrays (trajectories) in one vectorised check
                arr = np.asarray(value, dtype=float)
            except (ValueError, TypeError):
                arr = None
            if arr is not None:
                if np.all(np.isfinite(arr)):
                    return None
                idx = np.argwhere(~np.isfinite(arr))[0]
                return path + "".join(f"[{int(i)}]" for i in idx)
        for i, v in enumerate(value):
            bad = _nonfinite_path(v, f"{path}[{i}]")
            if bad:
                return bad
    return None


# --- images and cameras -----------------------------------------------------------------


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's frame header, so nothing is decoded that is not wanted.

    A JPEG claiming 30000x30000 pixels in 1.5 KB would otherwise be decompressed (gigabytes)
    before any size check could look at it.
    """
    if not data.startswith(b"\xff\xd8"):
        raise _bad("image data is not a JPEG (no SOI marker)")
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise _bad(f"JPEG data does not decode: no marker at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in _SOF:
            if i + 9 > len(data):
                break
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return w, h
        if marker == 0xDA or seg < 2:  # scan data before any frame header
            break
        i += 2 + seg
    raise _bad("JPEG data does not decode: no frame header (SOF) giving its size")


class Image(Message, kw_only=True, forbid_unknown_fields=True):
    """A raw image: row-major bytes, ``rgb8`` (HxWx3), ``mono8`` (HxW) or ``jpeg``.

    Decode with grasp_robotics.images.image_to_array (the contract holds no OpenCV).
    """

    width: int
    height: int
    encoding: str = "rgb8"
    data: bytes
    stamp: float = 0.0

    def validate(self) -> None:
        if self.encoding not in ENCODINGS:
            raise _bad(f"image encoding {self.encoding!r} not one of {', '.join(ENCODINGS)}")
        if not (0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE):
            raise _bad(f"image size {self.width}x{self.height} outside 1..{MAX_IMAGE_SIDE}")
        if self.encoding == "jpeg":
            w, h = jpeg_size(self.data)  # from the header, before anything is decoded
            if (w, h) != (self.width, self.height):
                raise _bad(
                    f"the JPEG header says {w}x{h} but the image says {self.width}x{self.height}"
                )
            return
        channels = 3 if self.encoding == "rgb8" else 1
        expected = self.width * self.height * channels
        if len(self.data) != expected:
            raise _bad(
                f"{self.encoding} image {self.width}x{self.height} needs {expected} bytes, "
                f"got {len(self.data)}"
            )

    @classmethod
    def from_array(cls, arr: np.ndarray, stamp: float = 0.0) -> Image:
        """Wrap a uint8 array (H, W, 3) as rgb8 or (H, W) as mono8."""
        arr = np.ascontiguousarray(arr, dtype=np.uint8)
        enc = "rgb8" if arr.ndim == 3 else "mono8"
        return cls(
            width=arr.shape[1], height=arr.shape[0], encoding=enc, data=arr.tobytes(), stamp=stamp
        )


class CameraModel(Message, kw_only=True, forbid_unknown_fields=True):
    """Pinhole intrinsics and the camera's world pose when the frame was taken.

    ``rotation`` is the 3x3 world-from-camera matrix, row-major, MuJoCo convention: the camera
    looks along its -z axis, +y is image up, +x is image right.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    position: list[float]
    rotation: list[float]

    def validate(self) -> None:
        if len(self.position) != 3 or len(self.rotation) != 9:
            raise _bad("camera position needs 3 values and rotation 9")
        _finite("camera", [self.fx, self.fy, self.cx, self.cy, *self.position, *self.rotation])


class Frame(Message, kw_only=True, forbid_unknown_fields=True):
    """One rendered camera frame with everything needed to use it geometrically."""

    seq: int
    stamp: float  # wall clock (time.time()) when rendered
    sim_time: float
    image: Image
    camera: CameraModel
    arm_q: list[float]
    scene_seed: int

    def validate(self) -> None:
        self.image.validate()
        self.camera.validate()


# --- simulator -------------------------------------------------------------------------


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


class StateRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """The robot's state now (a few hundred bytes; no frame is rendered for it)."""


class ResetRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """A new scene from a seed; ``None`` fields are drawn from the seed."""

    seed: int
    gripper: str | None = None
    objects: list[str] | None = None
    distractors: int = 0
    poses: dict[str, list[float]] | None = None  # name -> (x, y, yaw) instead of the drawn pose

    def validate(self) -> None:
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


MAX_OWNERS = 4


def _lease_valid(owner: list[str], motion_id: str, heartbeat_timeout: float) -> None:
    """A motion must name its owners (liveliness keys) and the id its heartbeats carry."""
    if not owner:
        raise _bad(
            "a motion needs an owner: the liveliness keys of the caller (and of whoever it acts "
            "for), so the sim can stop the arm when they go (see grasp_bus.motion)"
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


class ExecuteRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """A joint trajectory: ``points[i]`` is the arm setpoint at time ``i * dt``."""

    points: list[list[float]]
    dt: float
    joints: list[str] = msgspec.field(default_factory=lambda: list(ARM_JOINT_NAMES))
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
        _lease_valid(self.owner, self.motion_id, self.heartbeat_timeout)


class ExecuteReply(Message, kw_only=True, forbid_unknown_fields=True):
    """How the arm tracked a trajectory."""

    samples: int
    sim_duration: float
    wall_duration: float
    final_q: list[float]
    max_tracking_error: list[float]
    held: str | None = None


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


class StopReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Acknowledges a stop."""

    stopped: bool


# --- perception ------------------------------------------------------------------------


class DetectRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """One image to detect objects in."""

    image: Image
    seq: int = 0

    def validate(self) -> None:
        self.image.validate()


class Detection(Message, kw_only=True, forbid_unknown_fields=True):
    """One detected object: class label, confidence, box (x1, y1, x2, y2) in pixels."""

    label: str
    score: float
    box: list[float]


class DetectReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Detections of one image and the model that produced them."""

    detections: list[Detection]
    model: str
    seq: int = 0
    inference_ms: float = 0.0
    stamp: float = 0.0  # the image's stamp (a streamed frame's render time), for latency


class AngleRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """A crop of the parallelepiped (square, as grasp_robotics.crops makes it)."""

    image: Image
    input: str = "rgb"

    def validate(self) -> None:
        self.image.validate()
        if self.input not in ("rgb", "binary"):
            raise _bad(f"input {self.input!r} not one of rgb, binary")


class AngleReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Estimated rotation in the image frame, degrees in [0, 180)."""

    angle_deg: float
    model: str


class ReloadRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Swap the weights of one input kind for a checkpoint file on the service's machine."""

    path: str
    input: str = "rgb"

    def validate(self) -> None:
        if not self.path.strip():
            raise _bad("reload path is empty")
        if self.input not in ("rgb", "binary"):
            raise _bad(f"input {self.input!r} not one of rgb, binary")


class ReloadReply(Message, kw_only=True, forbid_unknown_fields=True):
    """The model now serving ``input`` and the one it replaced."""

    model: str
    input: str
    previous: str


# --- planner ---------------------------------------------------------------------------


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


# --- health ----------------------------------------------------------------------------


class HealthRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Is this instance answering? (every service serves ``health``)."""


class HealthReply(Message, kw_only=True, forbid_unknown_fields=True):
    """One instance's health: answered on the same worker pool as every other query."""

    service: str
    instance: str
    pid: int
    uptime_s: float
    in_flight: int = 0  # queries being answered now
    answered: int = 0  # queries answered since start


# --- errors ----------------------------------------------------------------------------


class ErrorReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Payload of every error reply."""

    code: str
    message: str
    service: str = ""


# --- codec -----------------------------------------------------------------------------

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder] = {}


def encode(msg: msgspec.Struct) -> bytes:
    """Encode a message to msgpack bytes."""
    return _encoder.encode(msg)


def decode(payload: bytes | bytearray | memoryview, typ: type[T]) -> T:
    """Decode and validate; raise BusError(BAD_REQUEST) naming the type and the problem.

    An empty payload is accepted for messages whose fields all have defaults.
    """
    data = bytes(payload)
    if not data:
        try:
            msg = typ()
        except TypeError:
            raise _bad(f"empty payload, expected a {typ.__name__}") from None
    else:
        dec = _decoders.get(typ)
        if dec is None:
            dec = _decoders[typ] = msgspec.msgpack.Decoder(typ)
        try:
            msg = dec.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as err:
            raise _bad(f"payload is not a valid {typ.__name__}: {err}") from None
    if isinstance(msg, Message):
        bad = _nonfinite_path(msg, typ.__name__)
        if bad:
            raise _bad(f"{bad} is NaN or infinity: every number on the bus must be finite")
        msg.validate()
    return msg
