"""The planner's perception calls: detect and angle, each with its own timeout."""

from __future__ import annotations

import zenoh

from grasp_bus import keys
from grasp_bus.messages import AngleReply, AngleRequest, DetectReply, DetectRequest, Frame
from grasp_runtime.client import call_retry


def detect(
    session: zenoh.Session, frame: Frame, timeout: float, min_score: float | None = None
) -> DetectReply:
    """The detections in ``frame`` (with its camera, so the verifier reads them in metres).

    Asked on the arm's lane (``detect-priority``): the detector serves it before any other
    detect query, so a flood of them does not starve a pick (grasp_detector.lanes).
    """
    return call_retry(
        session,
        keys.DETECTOR_DETECT_PRIORITY,
        DetectRequest.for_frame(frame, min_score=min_score),
        DetectReply,
        timeout=timeout,
        startup=1.0,
    )


def angle(session: zenoh.Session, frame: Frame, box: list[float], timeout: float) -> AngleReply:
    """The angle service cuts its own crop from the frame at the detector's box."""
    return call_retry(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=frame.image, box=list(box), input="rgb"),
        AngleReply,
        timeout=timeout,
        startup=1.0,
    )
