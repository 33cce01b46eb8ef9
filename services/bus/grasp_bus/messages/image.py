"""Images and cameras: what a frame carries, checked without decoding any pixels."""

from __future__ import annotations

import numpy as np

from grasp_bus.messages.core import (
    ENCODINGS,
    MAX_IMAGE_SIDE,
    Message,
    _bad,
    _finite,
    jpeg_size,
)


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
