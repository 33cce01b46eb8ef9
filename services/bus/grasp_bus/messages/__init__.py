"""Typed messages, defined once, encoded as msgpack.

Decoding checks types and field names, then each message's ``validate()`` checks what types
cannot (image byte counts, finite numbers), so a bad payload becomes a clear error reply.
New fields get defaults; a breaking change is a new key version (see grasp_bus.keys).

The types live in modules by topic (core, image, robot, motion, perception, pick, health);
import them from here, ``grasp_bus.messages``, which re-exports every public name.
"""

from grasp_bus.messages.core import (
    ARM_JOINT_NAMES,
    ENCODINGS,
    GRIPPER_NAMES,
    MAX_DISTRACTORS,
    MAX_IMAGE_SIDE,
    OBJECT_NAMES,
    Message,
    T,
    decode,
    encode,
    jpeg_size,
)
from grasp_bus.messages.health import (
    ErrorReply,
    HealthReply,
    HealthRequest,
)
from grasp_bus.messages.image import (
    CameraModel,
    Frame,
    Image,
)
from grasp_bus.messages.motion import (
    MAX_GRIPPER_EVENTS,
    MAX_OWNERS,
    ExecuteReply,
    ExecuteRequest,
    GripperEvent,
    GripperReply,
    GripperRequest,
    Heartbeat,
    ObjectPose,
    StopReply,
    StopRequest,
    TraceReply,
    TraceRequest,
    TruthReply,
    TruthRequest,
)
from grasp_bus.messages.perception import (
    AngleReply,
    AngleRequest,
    Detection,
    DetectReply,
    DetectRequest,
    ReloadReply,
    ReloadRequest,
)
from grasp_bus.messages.pick import (
    ErrorInfo,
    GraspRequest,
    GraspResult,
    PickProgress,
    Stage,
)
from grasp_bus.messages.robot import (
    CameraMount,
    CaptureRequest,
    GripperInfo,
    JointInfo,
    ObjectInfo,
    ResetRequest,
    RobotDescription,
    RobotState,
    ScaraGeometry,
    SceneReply,
    StateRequest,
)

__all__ = [
    "T",
    "OBJECT_NAMES",
    "GRIPPER_NAMES",
    "ARM_JOINT_NAMES",
    "ENCODINGS",
    "MAX_DISTRACTORS",
    "MAX_IMAGE_SIDE",
    "Message",
    "jpeg_size",
    "encode",
    "decode",
    "Image",
    "CameraModel",
    "Frame",
    "JointInfo",
    "ScaraGeometry",
    "GripperInfo",
    "CameraMount",
    "ObjectInfo",
    "RobotDescription",
    "RobotState",
    "StateRequest",
    "ResetRequest",
    "SceneReply",
    "CaptureRequest",
    "MAX_OWNERS",
    "Heartbeat",
    "MAX_GRIPPER_EVENTS",
    "GripperEvent",
    "ExecuteRequest",
    "GripperRequest",
    "GripperReply",
    "ExecuteReply",
    "TruthRequest",
    "ObjectPose",
    "TruthReply",
    "TraceRequest",
    "TraceReply",
    "StopRequest",
    "StopReply",
    "DetectRequest",
    "Detection",
    "DetectReply",
    "AngleRequest",
    "AngleReply",
    "ReloadRequest",
    "ReloadReply",
    "GraspRequest",
    "Stage",
    "PickProgress",
    "ErrorInfo",
    "GraspResult",
    "HealthRequest",
    "HealthReply",
    "ErrorReply",
]
