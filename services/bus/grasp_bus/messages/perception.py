"""Perception: object detection, the parallelepiped's angle and swapping model weights."""

from __future__ import annotations

from grasp_bus.messages.audit import check_caller
from grasp_bus.messages.core import Message, _bad, _finite
from grasp_bus.messages.image import CameraModel, Frame, Image

MAX_CAMERA_HEIGHT = 10.0  # m; a camera further above the table than this is a mistake
# The score from which a detection counts as found, defined once: the detector reports down to
# it by default, and the planner, the console and acquisition choose among boxes above it.
SCORE_THRESHOLD = 0.5
# How a DetectReply's boxes were checked (DetectReply.verification).
VERIFIED_METRIC = "metric"  # every box re-read by the metric verifier, in metres (the camera)
VERIFIED_NO_CAMERA = "no_camera"  # the request had no camera: the detector alone answered
VERIFIED_NONE = "none"  # the detector has no verifier (e.g. the classic detector)
VERIFICATIONS = (VERIFIED_METRIC, VERIFIED_NO_CAMERA, VERIFIED_NONE)
INPUTS = ("rgb", "binary")  # the angle network's two inputs (the paper's RGB and binary crops)
MAX_CHECKPOINT = (
    3 * 1024 * 1024
)  # bytes: a ReloadRequest's checkpoint (the served ones are 0.43 MB)


class DetectRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """One image to detect objects in, with the camera that took it.

    ``camera`` (intrinsics and world pose, the Frame's own ``CameraModel``) lets the detector
    read a box's size in metres, which tells a cylinder's top from a flat disc or a ball
    (issue 15). It is optional: a plain client with only an image still gets boxes, from the
    detector alone, and the reply says so (``DetectReply.verification``).
    """

    image: Image
    seq: int = 0
    # Report detections down to this score instead of the detector's own threshold: the
    # planner asks for weak candidates to look at them again from closer (issue 15).
    min_score: float | None = None
    camera: CameraModel | None = None

    @classmethod
    def for_frame(cls, frame: Frame, min_score: float | None = None) -> DetectRequest:
        """The request for a sim Frame: its image, seq and camera."""
        return cls(image=frame.image, seq=frame.seq, min_score=min_score, camera=frame.camera)

    def validate(self) -> None:
        self.image.validate()
        if self.min_score is not None and not 0.0 <= self.min_score <= 1.0:
            raise _bad(f"min_score must lie in [0, 1], got {self.min_score}")
        if self.camera is not None:
            check_camera_for(self.camera, self.image)


def check_camera_for(camera: CameraModel, image: Image) -> None:
    """Refuse a camera that cannot have taken ``image`` (size) or stands below the table."""
    camera.validate()
    if (camera.width, camera.height) != (image.width, image.height):
        raise _bad(
            f"the camera is {camera.width}x{camera.height} but the image is "
            f"{image.width}x{image.height}"
        )
    if not camera.fx > 0 or not camera.fy > 0:
        raise _bad(f"camera focal lengths must be positive, got fx={camera.fx} fy={camera.fy}")
    h = camera_height(camera)
    if not 0.0 < h <= MAX_CAMERA_HEIGHT:
        raise _bad(
            f"the camera's height above the table must lie in (0, {MAX_CAMERA_HEIGHT}] m, got {h}"
        )


def camera_height(camera: CameraModel) -> float:
    """The camera's height above the table (m).

    A camera pose is in the sim's world frame, whose z = 0 is the table top
    (grasp_sim.catalogue.TABLE_TOP_Z; docs/architecture.md).
    """
    return float(camera.position[2])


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
    # How the boxes were checked: "metric" (the verifier read each in metres, from the
    # request's camera), "no_camera" (the request had none: the detector alone answered),
    # "none" (this detector has no verifier).
    verification: str = VERIFIED_NONE

    def validate(self) -> None:
        if self.verification not in VERIFICATIONS:
            raise _bad(f"verification {self.verification!r} not one of {', '.join(VERIFICATIONS)}")


class AngleRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """The parallelepiped in a frame: the image and the detector's box around it.

    grasp-angle cuts its own crop (the paper's square padding, resized to the network's
    input, grasp_robotics.crops), so every caller sends what it has and no caller crops.
    ``want_crop`` returns that crop in the reply (acquisition stores exactly what was read).
    """

    image: Image
    box: list[float]  # x1, y1, x2, y2 in the image's pixels
    input: str = "rgb"
    want_crop: bool = False

    def validate(self) -> None:
        self.image.validate()
        if self.input not in INPUTS:
            raise _bad(f"input {self.input!r} not one of {', '.join(INPUTS)}")
        check_box(self.box, self.image.width, self.image.height)


def check_box(box: list[float], width: int, height: int) -> None:
    """Refuse a box that is not (x1, y1, x2, y2) with x1 < x2, y1 < y2, overlapping the image."""
    if len(box) != 4:
        raise _bad(f"box needs 4 values (x1, y1, x2, y2), got {len(box)}")
    _finite("box", box)
    x1, y1, x2, y2 = box
    if not (x1 < x2 and y1 < y2):
        raise _bad(f"box {box} needs x1 < x2 and y1 < y2")
    if x2 <= 0 or y2 <= 0 or x1 >= width or y1 >= height:
        raise _bad(f"box {box} lies outside the {width}x{height} image")


class AngleReply(Message, kw_only=True, forbid_unknown_fields=True):
    """Estimated rotation in the image frame, degrees in [0, 180)."""

    angle_deg: float
    model: str
    crop: Image | None = None  # the crop the network read, when the request asked for it


class ReloadRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Serve these checkpoint bytes (a grasp_angle checkpoint file) for one input kind.

    The bytes travel in the request, so the caller and the service need no shared disk: each
    service may run on another machine. The service loads them ``weights_only`` and replies
    with their SHA-256.
    """

    checkpoint: bytes
    input: str = "rgb"
    caller: str = ""  # who asks, in the caller's own words, for the angle audit (not checked)

    def validate(self) -> None:
        check_caller(self.caller)
        if not self.checkpoint:
            raise _bad("reload checkpoint is empty")
        if len(self.checkpoint) > MAX_CHECKPOINT:
            raise _bad(
                f"reload checkpoint is {len(self.checkpoint)} bytes, over the "
                f"{MAX_CHECKPOINT}-byte limit"
            )
        if self.input not in INPUTS:
            raise _bad(f"input {self.input!r} not one of {', '.join(INPUTS)}")


class WeightsRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Ask the angle service for the checkpoint it serves for one input kind."""

    input: str = "rgb"

    def validate(self) -> None:
        if self.input not in INPUTS:
            raise _bad(f"input {self.input!r} not one of {', '.join(INPUTS)}")


class WeightsReply(Message, kw_only=True, forbid_unknown_fields=True):
    """The served checkpoint itself (a grasp_angle checkpoint file's bytes) and its id.

    Acquisition fine-tunes from exactly these weights and compares against them, wherever
    the service runs (grasp retrain-angle).
    """

    model: str
    input: str
    checkpoint: bytes


class ReloadReply(Message, kw_only=True, forbid_unknown_fields=True):
    """The model now serving ``input`` and the one it replaced."""

    model: str
    input: str
    previous: str
    sha256: str = ""  # of the checkpoint bytes now served
