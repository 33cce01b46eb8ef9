"""grasp-detector on the bus: answers detect queries and, in stream mode, detects on frames.

Query ``grasp/detector/v3/detect``: DetectRequest (an rgb8 or JPEG image of the sim's frame
size, and optionally the camera that took it) -> DetectReply (class, score, box in pixels,
model id, inference time, and ``verification``: "metric" where the verifier read each box in
metres from the request's camera, "no_camera" where the request had none and the detector
answered alone, "none" for a detector without a verifier). A wrong size, shape or encoding,
a camera of another size than the image, bytes that do not decode, or an oversized payload
get an error reply that says which; the service keeps serving.

Query ``grasp/detector/v3/detect-priority``: the same, for the arm (the planner; on a secure
bus no other identity may ask it). grasp_detector.lanes serves it first and keeps a slot free
for it, and answers ``busy`` at once to shared queries beyond a short queue: a flood of detect
queries does not starve a pick.

Stream mode: subscribes to ``grasp/sim/v3/frame`` and publishes a DetectReply per processed
frame on ``grasp/detector/v3/detections`` (congestion control DROP). Only the latest frame
is kept (a one-slot ring, like zenoh.handlers.RingChannel(1)): a frame that arrives while
the model is busy replaces the waiting one, and a frame older than ``max_frame_age`` is
dropped, so detections never lag behind a queue. Replicas share the stream: each instance in
stream mode holds a ``grasp/detector/v3/stream/<instance>`` token and takes the frames whose
``seq`` modulo the number of such instances is its rank, so every frame is processed once;
when one goes, its token goes and the others take its share.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid

import numpy as np
import zenoh

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CameraModel,
    DetectReply,
    DetectRequest,
    Frame,
    Image,
    decode,
)
from grasp_detector.detect import Detector
from grasp_detector.lanes import Lanes
from grasp_detector.model import IMAGE_SIZE
from grasp_robotics.images import image_to_array
from grasp_runtime import publish
from grasp_runtime.presence import Presence
from grasp_runtime.server import Handler, Service

log = logging.getLogger("grasp-detector")

# an rgb8 frame is 150 KB; a JPEG is smaller: the contract's limit leaves room and stops abuse
MAX_PAYLOAD = limits.request_limit("detector", "detect")


def image_array(image: Image, size: int = IMAGE_SIZE) -> np.ndarray:
    """Decode a request image to uint8 RGB (size, size, 3); BusError(BAD_REQUEST) if it can't."""
    if image.encoding not in ("rgb8", "jpeg"):
        raise BusError(
            ErrorCode.BAD_REQUEST,
            f"the detector takes rgb8 or jpeg images, got {image.encoding!r}",
        )
    if image.encoding == "rgb8" and (image.width, image.height) != (size, size):
        raise BusError(
            ErrorCode.BAD_REQUEST,
            f"the detector takes {size}x{size} rgb8 images, got {image.width}x{image.height}",
        )
    arr = image_to_array(image)  # checks the byte count; decodes JPEG (BAD_REQUEST if it can't)
    if arr.ndim != 3 or arr.shape != (size, size, 3):
        h, w = arr.shape[:2]
        raise BusError(
            ErrorCode.BAD_REQUEST,
            f"the detector takes {size}x{size} images, the {image.encoding} decodes to {w}x{h}",
        )
    return arr


class DetectorService:
    """The detect query and the optional frame stream around one Detector."""

    def __init__(
        self,
        session: zenoh.Session,
        detector: Detector,
        stream: bool = True,
        workers: int = 2,
        max_frame_age: float = 1.0,
        instance: str | None = None,
        stream_detector: Detector | None = None,
    ) -> None:
        self.session = session
        self.detector = detector
        # the stream may run a cheaper pipeline (main's --stream-tta): at the camera's rate
        # the queries' three views would take most of a core of this 2-core machine
        self.stream_detector = stream_detector or detector
        self.max_frame_age = max_frame_age
        self.stats = {
            "queries": 0,
            "frames_in": 0,
            "frames_done": 0,
            "frames_stale": 0,
            "frames_other": 0,  # another replica's share
            "frames_yielded": 0,  # skipped because a detect query was waiting or running
        }
        self._queries_active = 0
        self.lanes = Lanes(workers)
        self.instance = instance or uuid.uuid4().hex[:12]
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._latest: zenoh.Sample | None = None
        self._wake = threading.Event()
        self._sub = None
        self._pub = None
        self._worker = None
        self._presence: Presence | None = None
        self._stream_token = None
        if stream:
            self._presence = Presence(session)
            self._stream_token = session.liveliness().declare_token(
                keys.stream_token("detector", self.instance)
            )
            self._pub = session.declare_publisher(
                keys.DETECTOR_DETECTIONS, congestion_control=zenoh.CongestionControl.DROP
            )
            self._worker = threading.Thread(
                target=self._stream_loop, name="detector-stream", daemon=True
            )
            self._worker.start()
            self._sub = session.declare_subscriber(keys.SIM_FRAME, self._on_frame)
        self.service = Service(
            session,
            "detector",
            {
                "detect": Handler(DetectRequest, self.on_detect, max_payload=MAX_PAYLOAD),
                "detect-priority": Handler(
                    DetectRequest, self.on_detect_priority, max_payload=MAX_PAYLOAD
                ),
            },
            workers=self.lanes.threads(),
            instance=self.instance,
        )

    def run(
        self,
        rgb: np.ndarray,
        seq: int = 0,
        stamp: float = 0.0,
        min_score: float | None = None,
        detector: Detector | None = None,
        camera: CameraModel | None = None,
    ) -> DetectReply:
        """Detect in one image (down to ``min_score`` if given) and wrap the result as a reply.

        ``camera`` (the image's) lets a metric verifier read the boxes in metres; without it
        the detector answers alone and the reply says so (``verification``). A bad_request
        BusError where the detector refuses what the request holds.
        """
        detector = detector or self.detector
        t = time.perf_counter()
        try:
            dets = detector.detect(rgb, min_score, camera=camera)
        except ValueError as err:  # what the request holds (the image itself was validated)
            raise BusError(ErrorCode.BAD_REQUEST, str(err), service="detector") from None
        ms = (time.perf_counter() - t) * 1000
        return DetectReply(
            detections=dets,
            model=detector.model_id,
            seq=seq,
            inference_ms=round(ms, 3),
            stamp=stamp,
            verification=detector.verification(camera),
        )

    def on_detect(self, req: DetectRequest, priority: bool = False) -> DetectReply:
        """The detect query (the stream skips frames while one is waiting or running)."""
        rgb = image_array(req.image)
        with self._lock:
            self.stats["queries"] += 1
            self._queries_active += 1
        try:
            with self.lanes.slot(priority):
                return self.run(
                    rgb,
                    seq=req.seq,
                    stamp=req.image.stamp,
                    min_score=req.min_score,
                    camera=req.camera,
                )
        finally:
            with self._lock:
                self._queries_active -= 1

    def on_detect_priority(self, req: DetectRequest) -> DetectReply:
        """The arm's detect query: first in line, with a slot of its own (grasp_detector.lanes)."""
        return self.on_detect(req, priority=True)

    # --- stream mode -------------------------------------------------------------------

    def _on_frame(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._latest = sample  # replaces a frame still waiting: latest only
            self.stats["frames_in"] += 1
        self._wake.set()

    def _my_share(self, seq: int) -> bool:
        """Whether this replica processes frame ``seq`` (all of them while it is alone)."""
        members = self._presence.instances("detector", kind="stream") if self._presence else []
        if self.instance not in members:
            return True  # not yet seen in our own cache: better twice than never
        return seq % len(members) == members.index(self.instance)

    def _stream_loop(self) -> None:
        while not self._closing.is_set():
            if not self._wake.wait(timeout=0.5):
                continue
            with self._lock:
                sample, self._latest = self._latest, None
                self._wake.clear()
            if sample is None:
                continue
            try:
                frame = decode(sample.payload.to_bytes(), Frame)
                if not self._my_share(frame.seq):
                    with self._lock:
                        self.stats["frames_other"] += 1
                    continue
                with self._lock:
                    busy = self._queries_active > 0
                    if busy:
                        self.stats["frames_yielded"] += 1
                if busy:  # queries first: the planner waits on them, nobody waits on a frame
                    continue
                if self.max_frame_age > 0 and time.time() - frame.stamp > self.max_frame_age:
                    with self._lock:
                        self.stats["frames_stale"] += 1
                    continue
                reply = self.run(
                    image_array(frame.image),
                    seq=frame.seq,
                    stamp=frame.stamp,
                    detector=self.stream_detector,
                    camera=frame.camera,
                )
                publish.put(self._pub, reply)
                with self._lock:
                    self.stats["frames_done"] += 1
            except BusError as err:
                log.warning("frame skipped: %s", err.message)
            except Exception:  # a bad frame must not stop the stream
                log.exception("detection on a streamed frame failed")

    def close(self) -> None:
        """Stop answering and streaming."""
        self._closing.set()
        if self._sub is not None:
            self._sub.undeclare()
        if self._stream_token is not None:
            self._stream_token.undeclare()
        if self._presence is not None:
            self._presence.close()
        self.service.close()
        if self._worker is not None:
            self._wake.set()
            self._worker.join(timeout=5)
        if self._pub is not None:
            self._pub.undeclare()
        log.info("stats: %s, %d shared queries refused busy", self.stats, self.lanes.refused)
