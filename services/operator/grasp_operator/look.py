"""What the detector and the angle service see in one frame: ``grasp snapshot`` and the console."""

from __future__ import annotations

import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    SCORE_THRESHOLD,
    AngleReply,
    AngleRequest,
    Detection,
    DetectReply,
    DetectRequest,
    Frame,
)
from grasp_runtime.client import call_retry


def look(
    session: zenoh.Session, frame: Frame, timeout: float = 5.0
) -> tuple[list[Detection], float | None, list[str]]:
    """Detections, the best parallelepiped's image angle (or None) and the models used.

    The frame travels with its camera (DetectRequest.for_frame), so the served detector's
    verifier reads boxes in metres; the angle service gets the frame and the box and cuts
    its own crop. Detections at SCORE_THRESHOLD or more; a BusError if a service does not
    answer.
    """
    rep = call_retry(
        session,
        keys.DETECTOR_DETECT,
        DetectRequest.for_frame(frame),
        DetectReply,
        timeout,
        startup=1.0,
    )
    dets = [d for d in rep.detections if d.score >= SCORE_THRESHOLD]
    notes = [rep.model]
    angle = None
    boxes = [d for d in dets if d.label == "parallelepiped"]
    if boxes:
        box = max(boxes, key=lambda d: d.score).box
        a = call_retry(
            session,
            keys.ANGLE_ESTIMATE,
            AngleRequest(image=frame.image, box=box),
            AngleReply,
            timeout,
            startup=1.0,
        )
        angle = a.angle_deg
        notes.append(a.model)
    return dets, angle, notes
