"""What the detector and the angle service see in one image: ``grasp snapshot`` and the console."""

from __future__ import annotations

import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    Detection,
    DetectReply,
    DetectRequest,
    Image,
)
from grasp_robotics.crops import square_crop
from grasp_robotics.images import image_to_array
from grasp_runtime.client import call_retry

MIN_SCORE = 0.5


def look(
    session: zenoh.Session,
    image: Image,
    timeout: float = 5.0,
    camera_height: float | None = None,
) -> tuple[list[Detection], float | None, list[str]]:
    """Detections, the best parallelepiped's image angle (or None) and the models used.

    ``camera_height``: the camera's height above the table (m), which the served detector's
    verifier needs (grasp_bus.messages.frame_camera_height gives a Frame's).

    Detections at ``MIN_SCORE`` or more; a BusError if the detector does not answer.
    """
    rep = call_retry(
        session,
        keys.DETECTOR_DETECT,
        DetectRequest(image=image, camera_height=camera_height),
        DetectReply,
        timeout,
        startup=1.0,
    )
    dets = [d for d in rep.detections if d.score >= MIN_SCORE]
    notes = [rep.model]
    angle = None
    boxes = [d for d in dets if d.label == "parallelepiped"]
    if boxes:
        crop = square_crop(image_to_array(image), max(boxes, key=lambda d: d.score).box)
        a = call_retry(
            session,
            keys.ANGLE_ESTIMATE,
            AngleRequest(image=Image.from_array(crop)),
            AngleReply,
            timeout,
            startup=1.0,
        )
        angle = a.angle_deg
        notes.append(a.model)
    return dets, angle, notes
