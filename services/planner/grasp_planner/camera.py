"""From pixels to the table and back, with the camera model that came with the frame."""

from __future__ import annotations

import math

import numpy as np

from grasp_bus.messages import CameraModel


def _rotation(cam: CameraModel) -> np.ndarray:
    return np.asarray(cam.rotation, dtype=float).reshape(3, 3)


def pixel_to_plane(cam: CameraModel, u: float, v: float, z: float) -> np.ndarray:
    """World point where the ray through pixel (u, v) meets the horizontal plane at height z.

    Pixel coordinates are pixel-edge based (the image centre is (w/2, h/2)); the camera looks
    along its -z axis with +y up (MuJoCo convention).
    """
    d_cam = np.array([(u - cam.cx) / cam.fx, -(v - cam.cy) / cam.fy, -1.0])
    d = _rotation(cam) @ d_cam
    origin = np.asarray(cam.position, dtype=float)
    if abs(d[2]) < 1e-9:
        raise ValueError("the pixel's ray is parallel to the table")
    t = (z - origin[2]) / d[2]
    if t <= 0:
        raise ValueError(f"the plane z={z:.3f} is behind the camera")
    return origin + t * d


def world_to_pixel(cam: CameraModel, p: np.ndarray) -> tuple[float, float]:
    """Project a world point into the image (pixel-edge coordinates)."""
    rel = _rotation(cam).T @ (np.asarray(p, dtype=float) - np.asarray(cam.position, dtype=float))
    if rel[2] >= 0:
        raise ValueError("point is behind the camera")
    return cam.cx + cam.fx * rel[0] / -rel[2], cam.cy - cam.fy * rel[1] / -rel[2]


def image_angle_to_yaw(cam: CameraModel, angle_deg: float) -> float:
    """World yaw (rad) of a horizontal axis seen at ``angle_deg`` in the image.

    Image angles run from image +x towards image up (grasp_robotics.crops.image_angle_deg).
    """
    r = _rotation(cam)
    a = math.radians(angle_deg)
    d = math.cos(a) * r[:, 0] + math.sin(a) * r[:, 1]
    return math.atan2(d[1], d[0])
