"""The classic baseline: cv2.minAreaRect on the object's mask, no learning.

Shows what the CNN is worth: the binary mask of a crop (grasp_robotics.crops.binarize), its
largest outer contour, the minimum-area rectangle around it, and the angle of its long side.
"""

from __future__ import annotations

import cv2
import numpy as np

from grasp_robotics.crops import binarize


def mask_angle(mask: np.ndarray) -> float:
    """Angle in [0, 180) of the long side of the largest blob's minimum-area rectangle.

    Measured from image +x towards image up (grasp_robotics.crops convention); cv2's own angle
    convention changed between versions, so the angle is taken from the box corners.
    """
    m = (np.asarray(mask) > 127).astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return 0.0
    pts = cv2.boxPoints(cv2.minAreaRect(max(contours, key=cv2.contourArea)))
    e1, e2 = pts[1] - pts[0], pts[2] - pts[1]
    dx, dy = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    return float(np.degrees(np.arctan2(-dy, dx)) % 180.0)  # image y points down


def classic_angle(crop: np.ndarray) -> float:
    """Baseline angle of an RGB crop (binarised first) or of a binary crop."""
    crop = np.asarray(crop)
    return mask_angle(binarize(crop) if crop.ndim == 3 else crop)
