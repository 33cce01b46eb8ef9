"""Perception: object detection, the parallelepiped's angle and swapping model weights."""

from __future__ import annotations

from grasp_bus.messages.core import Message, _bad
from grasp_bus.messages.image import Frame, Image

MAX_CAMERA_HEIGHT = 10.0  # m; a DetectRequest's camera_height beyond this is a mistake


class DetectRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """One image to detect objects in."""

    image: Image
    seq: int = 0
    # Report detections down to this score instead of the detector's own threshold: the
    # planner asks for weak candidates to look at them again from closer (issue 15).
    min_score: float | None = None
    # The camera's height above the table (m) when the image was taken, looking straight
    # down: with it a box's size in pixels is a size in metres, which tells a cylinder's top
    # from a flat disc or a ball (issue 15). The served verifier needs it (for_frame fills it).
    camera_height: float | None = None

    @classmethod
    def for_frame(cls, frame: Frame, min_score: float | None = None) -> DetectRequest:
        """The request for a sim Frame: its image, seq and camera height (frame_camera_height)."""
        return cls(
            image=frame.image,
            seq=frame.seq,
            min_score=min_score,
            camera_height=frame_camera_height(frame),
        )

    def validate(self) -> None:
        self.image.validate()
        if self.min_score is not None and not 0.0 <= self.min_score <= 1.0:
            raise _bad(f"min_score must lie in [0, 1], got {self.min_score}")
        h = self.camera_height
        if h is not None and not 0.0 < h <= MAX_CAMERA_HEIGHT:
            raise _bad(f"camera_height must lie in (0, {MAX_CAMERA_HEIGHT}] m, got {h}")


def frame_camera_height(frame: Frame) -> float:
    """The frame's camera height above the table (m).

    A Frame's camera pose is in the sim's world frame, whose z = 0 is the table top
    (grasp_sim.catalogue.TABLE_TOP_Z; docs/architecture.md).
    """
    return float(frame.camera.position[2])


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


class WeightsRequest(Message, kw_only=True, forbid_unknown_fields=True):
    """Ask the angle service for the checkpoint it serves for one input kind."""

    input: str = "rgb"

    def validate(self) -> None:
        if self.input not in ("rgb", "binary"):
            raise _bad(f"input {self.input!r} not one of rgb, binary")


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
