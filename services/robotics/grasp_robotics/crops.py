"""The angle network's crops, made one way wherever it is fed (angle dataset, planner, acquire).

The detector's crop verifier cuts crops of its own (32x32, 1.3x the box, black beyond the
frame: grasp_detector.verifier); this module is only for the angle network.

The paper pads the detection box to a square and resizes it to 50x50, RGB and binary; the
angle network only ever sees crops made by this code, so training and serving agree.
"""

from __future__ import annotations

import cv2
import numpy as np

CROP_SIZE = 50
MARGIN = 0.15  # extra context around the box, as a fraction of its longer side


def square_crop(
    image: np.ndarray,
    box: tuple[float, float, float, float] | list[float],
    size: int = CROP_SIZE,
    margin: float = MARGIN,
) -> np.ndarray:
    """Square crop centred on ``box`` (x1, y1, x2, y2 pixels), side = longer side * (1+margin).

    Parts outside the image repeat the edge pixels; the result is resized to size x size.
    """
    x1, y1, x2, y2 = (float(v) for v in box)
    if not (np.isfinite([x1, y1, x2, y2]).all() and x2 > x1 and y2 > y1):
        raise ValueError(f"box {box} is not a valid x1, y1, x2, y2 box")
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    half = max(x2 - x1, y2 - y1) * (1 + margin) / 2
    a0, a1 = int(np.floor(cx - half)), int(np.ceil(cx + half))
    b0, b1 = int(np.floor(cy - half)), int(np.ceil(cy + half))
    side = max(a1 - a0, b1 - b0)
    a1, b1 = a0 + side, b0 + side
    h, w = image.shape[:2]
    pad = max(0, -a0, -b0, a1 - w, b1 - h)
    if pad:
        image = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        a0, a1, b0, b1 = a0 + pad, a1 + pad, b0 + pad, b1 + pad
    crop = image[b0:b1, a0:a1]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


def binarize(crop_rgb: np.ndarray) -> np.ndarray:
    """Object-white binary image of an RGB crop: Otsu on the distance from the border colour.

    The crop's border is mostly table, so its median colour is the background.
    """
    img = crop_rgb.astype(np.float32)
    border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
    bg = np.median(border, axis=0)
    dist = np.linalg.norm(img - bg, axis=2)
    dist = (255 * dist / max(float(dist.max()), 1e-6)).astype(np.uint8)
    _, out = cv2.threshold(dist, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return out


def image_angle_deg(axis_world: np.ndarray, cam_rotation: np.ndarray) -> float:
    """Angle in [0, 180) of a horizontal world direction as seen in the image.

    Measured from image +x (right) towards image up, counter-clockwise, as a person looking at
    the picture would; ``cam_rotation`` is world-from-camera (MuJoCo: camera x right, y up).
    """
    r = np.asarray(cam_rotation, dtype=float).reshape(3, 3)
    d = np.asarray(axis_world, dtype=float)
    return float(np.degrees(np.arctan2(d @ r[:, 1], d @ r[:, 0])) % 180.0)


def angle_error_deg(pred: np.ndarray | float, true: np.ndarray | float) -> np.ndarray:
    """Signed error folded onto the 180-degree circle, in [-90, 90)."""
    return (np.asarray(pred, dtype=float) - np.asarray(true, dtype=float) + 90.0) % 180.0 - 90.0
