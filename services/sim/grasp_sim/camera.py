"""The gripper camera's pinhole model, defined once from the MJCF's field of view.

Everything that needs the camera's focal length in pixels takes it from here: the sim's
frames (World.camera_intrinsics, the Frame's CameraModel), the detection datasets (each image
records its camera) and the datasets made before they did (record_camera derives the same
camera from the recorded height), so no focal length is written down anywhere.
"""

from __future__ import annotations

import functools
import math

import msgspec

from grasp_bus.messages import CameraModel
from grasp_sim.catalogue import CAMERA, IMAGE_SIZE, TABLE_TOP_Z

# world-from-camera rotation of a camera looking straight down, image +x = world +x
LOOKING_DOWN = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def pinhole(
    fovy_deg: float, width: int = IMAGE_SIZE[0], height: int = IMAGE_SIZE[1]
) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy (px) of a camera with vertical field of view ``fovy_deg``, square pixels.

    MuJoCo's camera model: fy = height / 2 / tan(fovy / 2), fx = fy, principal point centred.
    """
    fy = 0.5 * height / math.tan(0.5 * math.radians(fovy_deg))
    return fy, fy, width / 2.0, height / 2.0


@functools.cache
def gripper_fovy_deg() -> float:
    """The gripper camera's vertical field of view (degrees), read from the compiled MJCF."""
    from grasp_sim.model import compile_model

    m = compile_model("two", 0.002)
    return float(m.cam_fovy[m.camera(CAMERA).id])


def camera_model(
    position: list[float], rotation: list[float], width: int, height: int, fovy_deg: float
) -> CameraModel:
    """The CameraModel of the gripper camera at this pose, rendering ``width`` x ``height``."""
    fx, fy, cx, cy = pinhole(fovy_deg, width, height)
    return CameraModel(
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
        width=width,
        height=height,
        position=[float(v) for v in position],
        rotation=[float(v) for v in rotation],
    )


def record_camera(rec: dict) -> CameraModel | None:
    """The camera of a detection dataset's image record (grasp_sim.dataset), None if unknown.

    Records carry their ``camera`` since contract v3; an older record has only its
    ``camera_height``, and gets the gripper camera at that height looking straight down
    (the same intrinsics: its focal length is all a metric crop reads besides the height).
    """
    if rec.get("camera") is not None:
        return msgspec.convert(rec["camera"], CameraModel)
    h = rec.get("camera_height")
    if h is None:
        return None
    w, hh = int(rec.get("width", IMAGE_SIZE[0])), int(rec.get("height", IMAGE_SIZE[1]))
    return camera_model([0.0, 0.0, float(h) + TABLE_TOP_Z], LOOKING_DOWN, w, hh, gripper_fovy_deg())
