"""A classic OpenCV detector with the Faster R-CNN's contract: segmentation + shape features.

Why it works on these scenes: the table is a low-saturation texture, the arm and its shadows
are grey, the objects are saturated colours. So: threshold saturation (HSV), split the mask
into contours, and classify each blob from its shape and shading:

- toroid: a central hole (child contour in the hierarchy) of a sensible size;
- parallelepiped: rectangular (area / min-area-rect), elongated, a few straight sides;
- cylinder: round (circularity), seen from above a disc with part of its side, with a flat
  (uniformly shaded) top, unlike the smooth shading of a sphere or an ellipsoid;
- anything else (crosses: low solidity; capsules: too elongated; spheres and ellipsoids:
  no flat face; hexagonal prisms: round but polygonal) is an unknown object and rejected.

Scores are heuristic confidences: high when every feature is well inside its class's range,
lower for blobs cut by the image border, whose shape says less. Needs no torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from grasp_bus.messages import (
    OBJECT_NAMES,
    SCORE_THRESHOLD,
    VERIFIED_NONE,
    CameraModel,
    Detection,
)

MODEL_ID = "classic-opencv-v1"
CLASSES = OBJECT_NAMES


@dataclass
class Blob:
    """Shape and shading features of one segmented blob."""

    box: tuple[float, float, float, float]
    area: float
    circularity: float
    solidity: float
    rectangularity: float
    aspect: float
    hole: float  # area of the largest hole / area inside the outer contour
    hole_offset: float  # distance of that hole's centre from the blob's, over the blob radius
    flat: float  # fraction of inner pixels with (almost) no brightness gradient
    corners: int  # vertices of a polygon approximation (3 % of the perimeter)
    border: bool  # touches the image border


def segment(rgb: np.ndarray, min_saturation: int = 70, min_value: int = 25) -> np.ndarray:
    """Mask of saturated pixels (objects), opened to drop speckle."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = ((hsv[..., 1] > min_saturation) & (hsv[..., 2] > min_value)).astype(np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))


def blobs(rgb: np.ndarray, min_area: float = 60.0) -> list[Blob]:
    """Segment and measure every outer contour of at least ``min_area`` pixels."""
    h, w = rgb.shape[:2]
    mask = segment(rgb)
    v = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[..., 2].astype(np.float32)
    grad = np.hypot(
        cv2.Sobel(v, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(v, cv2.CV_32F, 0, 1, ksize=3)
    )
    grad /= 8.0  # Sobel 3x3 weights sum to 8 per side: per-pixel brightness change
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    out: list[Blob] = []
    if hierarchy is None:
        return out
    hier = hierarchy[0]
    kernel = np.ones((5, 5), np.uint8)
    for i, c in enumerate(contours):
        if hier[i][3] != -1:
            continue  # a hole, measured with its parent
        area = cv2.contourArea(c)
        if area < min_area:
            continue
        x, y, bw, bh = cv2.boundingRect(c)
        holes, child = [], hier[i][2]
        while child != -1:
            holes.append((cv2.contourArea(contours[child]), child))
            child = hier[child][0]
        hole, hole_offset = 0.0, 1.0
        if holes:
            hole_area, j = max(holes)
            hole = hole_area / area
            m_out, m_in = cv2.moments(c), cv2.moments(contours[j])
            if m_in["m00"] > 0:
                d = np.hypot(
                    m_in["m10"] / m_in["m00"] - m_out["m10"] / m_out["m00"],
                    m_in["m01"] / m_in["m00"] - m_out["m01"] / m_out["m00"],
                )
                hole_offset = float(d / np.sqrt(area / np.pi))
        perimeter = cv2.arcLength(c, True)
        hull_area = cv2.contourArea(cv2.convexHull(c))
        (_, _), (rw, rh), _ = cv2.minAreaRect(c)
        filled = np.zeros((bh + 4, bw + 4), np.uint8)
        cv2.drawContours(filled, [c - [x - 2, y - 2]], -1, 1, -1)
        inner = cv2.erode(filled, kernel) > 0
        g = grad[max(y - 2, 0) : y + bh + 2, max(x - 2, 0) : x + bw + 2]
        pad_y, pad_x = max(2 - y, 0), max(2 - x, 0)
        inner = inner[pad_y : pad_y + g.shape[0], pad_x : pad_x + g.shape[1]]
        flat = float((g[inner] < 0.5).mean()) if inner.any() else 0.0
        out.append(
            Blob(
                box=(float(x), float(y), float(x + bw), float(y + bh)),
                area=area,
                circularity=float(4 * np.pi * area / max(perimeter, 1e-6) ** 2),
                solidity=float(area / max(hull_area, 1e-6)),
                rectangularity=float(area / max(rw * rh, 1e-6)),
                aspect=float(max(rw, rh) / max(min(rw, rh), 1e-6)),
                hole=float(hole),
                hole_offset=hole_offset,
                flat=flat,
                corners=len(cv2.approxPolyDP(c, 0.03 * perimeter, True)),
                border=x <= 0 or y <= 0 or x + bw >= w or y + bh >= h,
            )
        )
    return out


def _ramp(x: float, lo: float, hi: float) -> float:
    """0 at lo, 1 at hi, linear between (a soft threshold)."""
    if hi == lo:
        return float(x >= hi)
    return float(np.clip((x - lo) / (hi - lo), 0.0, 1.0))


def classify(b: Blob) -> tuple[str, float] | None:
    """Class and confidence of one blob, or None for an unknown object."""
    # a ring's hole is central; a faceted ball's white highlight makes off-centre "holes"
    if 0.10 <= b.hole <= 0.45 and b.solidity > 0.85 and b.hole_offset < 0.25:
        return "toroid", (0.8 if b.border else 0.97) * _ramp(b.circularity, 0.6, 0.8) ** 0.25
    if b.border:
        return _classify_cut(b)
    if b.solidity < 0.85:
        return None  # a cross or another concave shape
    if b.aspect > 2.7:
        return None  # capsule-like: longer than the box
    if b.flat < 0.3:
        return None  # smooth shading everywhere: a sphere or an ellipsoid
    if b.rectangularity >= 0.86 and b.corners <= 6:
        conf = _ramp(b.rectangularity, 0.84, 0.9) * _ramp(b.aspect, 1.15, 1.35)
        return "parallelepiped", 0.95 * max(conf, 0.3)
    if b.circularity >= 0.68 and b.aspect <= 1.85:  # a cylinder off-centre shows its side
        if b.corners <= 6 and b.circularity < 0.85:
            return None  # round but polygonal: a hexagonal prism
        return "cylinder", 0.9 * _ramp(b.flat, 0.3, 0.5)
    return None


def _classify_cut(b: Blob) -> tuple[str, float] | None:
    """Blobs cut by the image border: their outline is partly the border, so lean on shading.

    A cut toroid opens its hole to the border (a C: concave, curved, no flat face); a cut
    box keeps flat faces and few straight sides; a cut cylinder is round where it is not cut.
    """
    if b.solidity < 0.85:
        return ("toroid", 0.6) if b.flat < 0.35 else None
    if (b.flat >= 0.8 and b.corners <= 5) or b.rectangularity >= 0.86:
        return "parallelepiped", 0.6
    if b.circularity >= 0.6:
        return "cylinder", 0.55
    return None


class ClassicDetector:
    """Segmentation + contour shape features behind the Detector contract (no learning)."""

    model_id = MODEL_ID

    def __init__(self, score_threshold: float = SCORE_THRESHOLD, min_area: float = 60.0) -> None:
        self.score_threshold = score_threshold
        self.min_area = min_area

    def verification(self, camera: CameraModel | None) -> str:
        """Always "none": nothing re-reads the blobs."""
        return VERIFIED_NONE

    def detect(
        self,
        rgb: np.ndarray,
        score_threshold: float | None = None,
        camera: CameraModel | None = None,
    ) -> list[Detection]:
        """Detections at or above ``score_threshold`` (default: the detector's), best first.

        ``camera`` is accepted for the Detector contract; colour blobs ignore it.
        """
        thr = self.score_threshold if score_threshold is None else score_threshold
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"expected a uint8 RGB image (H, W, 3), got {rgb.dtype} {rgb.shape}")
        dets = []
        for b in blobs(rgb, self.min_area):
            c = classify(b)
            if c is not None and c[1] >= thr and c[1] > 0:
                dets.append(Detection(label=c[0], score=round(c[1], 4), box=list(b.box)))
        dets.sort(key=lambda d: -d.score)
        return dets
