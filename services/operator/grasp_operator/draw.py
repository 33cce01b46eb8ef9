"""Drawing detections and the estimated angle on a frame, for people to look at."""

from __future__ import annotations

import math

import cv2
import numpy as np

from grasp_bus.messages import Detection

COLOURS = {"cylinder": (255, 80, 80), "parallelepiped": (80, 200, 80), "toroid": (80, 120, 255)}


def annotate(
    rgb: np.ndarray, dets: list[Detection], angle_deg: float | None = None, scale: int = 3
) -> np.ndarray:
    """An upscaled copy of the frame with boxes, labels, scores and the parallelepiped's axis."""
    img = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    for d in dets:
        c = COLOURS.get(d.label, (255, 255, 0))
        x1, y1, x2, y2 = (int(round(v * scale)) for v in d.box)
        cv2.rectangle(img, (x1, y1), (x2, y2), c, 2)
        text = f"{d.label} {d.score:.2f}"
        cv2.putText(
            img, text, (x1, max(12, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1, cv2.LINE_AA
        )
        if d.label == "parallelepiped" and angle_deg is not None:
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            r = 0.6 * max(x2 - x1, y2 - y1)
            a = math.radians(angle_deg)  # image angle: from +x towards image up
            p0 = (int(cx - r * math.cos(a)), int(cy + r * math.sin(a)))
            p1 = (int(cx + r * math.cos(a)), int(cy - r * math.sin(a)))
            cv2.line(img, p0, p1, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(
                img,
                f"{angle_deg:.1f} deg",
                (x1, y2 + 14),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
    return img
