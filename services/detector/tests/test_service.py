"""DetectorService in-process on a real router: detect, clear errors for bad input, stream."""

import contextlib
import threading
import time

import numpy as np
import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CameraModel,
    Detection,
    DetectReply,
    DetectRequest,
    Frame,
    Image,
    decode,
    encode,
)
from grasp_detector.service import DetectorService, image_array
from grasp_runtime.client import call, call_retry

RGB = np.random.default_rng(0).integers(0, 255, (224, 224, 3), dtype=np.uint8)


class StubDetector:
    """Reports the mean pixel value as the score of one fixed box: shows which image it saw.

    With a ``gate`` (a threading.Event) each detect() waits until the gate is open, so a test
    decides when the model is busy instead of guessing how long anything takes.
    """

    model_id = "stub-v0"

    def __init__(self, gate=None):
        self.gate = gate
        self.calls = 0
        self.heights = []  # the camera_height of each call, as the service passed it

    def detect(self, rgb, score_threshold=None, camera_height=None):
        self.calls += 1
        self.heights.append(camera_height)
        if self.gate is not None:
            self.gate.wait(timeout=60)
        return [Detection(label="toroid", score=float(rgb.mean()) / 255, box=[1, 2, 3, 4])]


def _wait(cond, what, timeout=20.0):
    """Poll ``cond`` until it holds; fail naming ``what`` after a generous ``timeout``."""
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


@pytest.fixture
def service(session):
    svc = DetectorService(session, StubDetector(), stream=True, max_frame_age=0)
    yield svc
    svc.close()


def _frame(seq, rgb=RGB, stamp=None):
    cam = CameraModel(
        fx=1, fy=1, cx=112, cy=112, width=224, height=224, position=[0, 0, 0], rotation=[0] * 9
    )
    return Frame(
        seq=seq,
        stamp=time.time() if stamp is None else stamp,
        sim_time=0.0,
        image=Image.from_array(rgb),
        camera=cam,
        arm_q=[0, 0, 0, 0],
        scene_seed=0,
    )


def test_detect(service, session):
    rep = call_retry(
        session,
        keys.DETECTOR_DETECT,
        DetectRequest(image=Image.from_array(RGB), seq=5),
        DetectReply,
    )
    assert rep.model == "stub-v0" and rep.seq == 5 and rep.detections[0].label == "toroid"
    assert abs(rep.detections[0].score - RGB.mean() / 255) < 1e-6


def test_camera_height_reaches_the_detector(service, session):
    req = DetectRequest(image=Image.from_array(RGB), camera_height=0.31)
    call_retry(session, keys.DETECTOR_DETECT, req, DetectReply)
    assert service.detector.heights[-1] == 0.31
    req.camera_height = -0.2
    with pytest.raises(BusError) as err:
        call_retry(session, keys.DETECTOR_DETECT, req, DetectReply)
    assert err.value.code == ErrorCode.BAD_REQUEST
    assert "camera_height must lie in (0, 10.0] m, got -0.2" in err.value.message


def test_served_detector_needs_the_camera_height(session, request):
    """The shipped verifier reads crops in metres: a request without the camera's height is
    a bad request that says so (nothing guessed), and the service goes on serving."""
    from grasp_detector.detect import make_detector

    # torchvision before MuJoCo's EGL context: the other order can crash importing triton
    detector = make_detector("faster-rcnn", tta="none")
    rgb, truth = request.getfixturevalue("render_scene")(7)
    observation_height = request.getfixturevalue("observation_height")
    svc = DetectorService(session, detector, stream=False)
    try:
        with pytest.raises(BusError) as err:
            call_retry(session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(rgb)),
                       DetectReply)  # fmt: skip
        assert err.value.code == ErrorCode.BAD_REQUEST
        assert "needs the camera's height above the table" in err.value.message
        with pytest.raises(BusError, match="needs the camera's height"):  # an empty frame too
            call_retry(session, keys.DETECTOR_DETECT,
                       DetectRequest(image=Image.from_array(np.zeros_like(rgb))), DetectReply)  # fmt: skip
        req = DetectRequest(image=Image.from_array(rgb), camera_height=observation_height)
        rep = call_retry(session, keys.DETECTOR_DETECT, req, DetectReply)
        assert sorted(d.label for d in rep.detections) == sorted(truth), rep.detections
    finally:
        svc.close()


def test_jpeg_accepted(service, session):
    import cv2

    ok, buf = cv2.imencode(".jpg", RGB[..., ::-1])
    img = Image(width=224, height=224, encoding="jpeg", data=buf.tobytes())
    rep = call_retry(session, keys.DETECTOR_DETECT, DetectRequest(image=img), DetectReply)
    assert rep.detections


def _raw(**image):
    return encode(DetectRequest(image=Image(**image)))


GOOD = encode(DetectRequest(image=Image.from_array(RGB)))


@pytest.mark.parametrize(
    "payload,code,text",
    [
        (
            _raw(width=224, height=224, data=RGB.tobytes()[:-5]),
            ErrorCode.BAD_REQUEST,
            "needs 150528 bytes, got 150523",
        ),
        (
            _raw(width=100, height=100, data=bytes(30000)),
            ErrorCode.BAD_REQUEST,
            "takes 224x224 rgb8 images, got 100x100",
        ),
        (
            _raw(width=224, height=224, encoding="bgr8", data=RGB.tobytes()),
            ErrorCode.BAD_REQUEST,
            "encoding 'bgr8' not one of rgb8, mono8, jpeg",
        ),
        (
            _raw(width=224, height=224, encoding="mono8", data=bytes(224 * 224)),
            ErrorCode.BAD_REQUEST,
            "got 'mono8'",
        ),
        (
            _raw(width=224, height=224, encoding="jpeg", data=b"\xff\xd8garbage"),
            ErrorCode.BAD_REQUEST,
            "does not decode",
        ),
        (GOOD[: len(GOOD) // 2], ErrorCode.BAD_REQUEST, "not a valid DetectRequest"),
        (b"\x93\x01\x02", ErrorCode.BAD_REQUEST, "not a valid DetectRequest"),
        (bytes(3 * 1024 * 1024), ErrorCode.PAYLOAD_TOO_LARGE, "exceeds the 1048576-byte limit"),
    ],
    ids=["byte-count", "size-100", "encoding", "mono8", "bad-jpeg", "truncated", "garbage", "huge"],
)
def test_bad_inputs_get_clear_errors_and_it_keeps_serving(service, session, payload, code, text):
    call_retry(
        session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(RGB)), DetectReply
    )
    with pytest.raises(BusError) as err:
        call(session, keys.DETECTOR_DETECT, None, DetectReply, payload=payload)
    assert err.value.code == code and text in err.value.message, err.value.message
    rep = call(
        session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(RGB)), DetectReply
    )
    assert rep.model == "stub-v0"


def test_jpeg_of_wrong_size_is_refused():
    import cv2

    ok, buf = cv2.imencode(".jpg", np.zeros((50, 80, 3), np.uint8))
    with pytest.raises(BusError, match="JPEG header says 80x50 but the image says 224x224"):
        image_array(Image(width=224, height=224, encoding="jpeg", data=buf.tobytes()))


@contextlib.contextmanager
def _streaming(session):
    """A frame publisher the service has subscribed to, and the detections it publishes."""
    got = []
    sub = session.declare_subscriber(
        keys.DETECTOR_DETECTIONS, lambda s: got.append(decode(s.payload.to_bytes(), DetectReply))
    )
    pub = session.declare_publisher(keys.SIM_FRAME)
    try:
        _wait(lambda: pub.matching_status.matching, "the service to subscribe to frames")
        yield pub, got
    finally:
        sub.undeclare()
        pub.undeclare()


def test_stream_publishes_detections_for_frames(service, session):
    """One detection per streamed frame, in order, from the model (frames sent one at a time,
    each after the previous one's detections, so the one-slot buffer never replaces any)."""
    with _streaming(session) as (pub, got):
        for seq in range(1, 6):
            pub.put(encode(_frame(seq)))
            _wait(lambda n=seq: len(got) >= n, f"the detections of frame {seq}")
    assert [r.seq for r in got] == [1, 2, 3, 4, 5]
    assert all(r.model == "stub-v0" and r.stamp > 0 for r in got)


def test_the_stream_may_run_its_own_cheaper_detector(session):
    """--stream-tta: frames go to the stream's detector, queries to the main one."""
    fast = StubDetector()
    fast.model_id = "stub-one-view"
    svc = DetectorService(
        session, StubDetector(), stream=True, max_frame_age=0, stream_detector=fast
    )
    try:
        with _streaming(session) as (pub, got):
            pub.put(encode(_frame(1)))
            _wait(lambda: len(got) >= 1, "the detections of frame 1")
            rep = call_retry(
                session,
                keys.DETECTOR_DETECT,
                DetectRequest(image=Image.from_array(RGB)),
                DetectReply,
            )
    finally:
        svc.close()
    assert got[0].model == "stub-one-view" and fast.calls == 1
    assert rep.model == "stub-v0" and svc.detector.calls == 1


def test_stream_keeps_only_the_latest_frame(router):
    """A busy model sees the newest frame next, never a backlog; stale frames are dropped.

    The model is held busy by a gate the test opens, so what happens does not depend on
    how fast anything runs.
    """
    from grasp_runtime.config import make_config

    with zenoh.open(make_config(connect=[router], connect_timeout=10)) as s:
        gate = threading.Event()
        det = StubDetector(gate=gate)
        got = []
        sub = s.declare_subscriber(
            keys.DETECTOR_DETECTIONS,
            lambda x: got.append(decode(x.payload.to_bytes(), DetectReply)),
        )
        svc = DetectorService(s, det, stream=True, max_frame_age=60.0)
        pub = s.declare_publisher(keys.SIM_FRAME)
        try:
            _wait(lambda: pub.matching_status.matching, "the service to subscribe to frames")
            pub.put(encode(_frame(1, stamp=time.time() - 3600)))  # an hour old: stale
            _wait(lambda: svc.stats["frames_stale"] == 1, "the stale frame to be dropped")
            pub.put(encode(_frame(2)))
            _wait(lambda: det.calls == 1, "the model to start on frame 2")  # now it is busy
            for seq in range(3, 22):  # 19 frames while the model works on frame 2
                pub.put(encode(_frame(seq)))
            _wait(lambda: svc.stats["frames_in"] == 21, "every frame to reach the service")
            gate.set()
            _wait(lambda: any(r.seq == 21 for r in got), "the detections of the latest frame")
        finally:
            gate.set()
            sub.undeclare()
            pub.undeclare()
            svc.close()
    assert [r.seq for r in got] == [2, 21]  # frames 3..20 were replaced while it was busy
    assert det.calls == 2 and svc.stats["frames_stale"] == 1  # the stale one never detected


def test_service_survives_a_detector_error(session):
    class Broken(StubDetector):
        def detect(self, rgb, score_threshold=None, camera_height=None):
            raise RuntimeError("boom")

    svc = DetectorService(session, Broken(), stream=False)
    try:
        for _ in range(2):
            with pytest.raises(BusError) as err:
                call_retry(
                    session,
                    keys.DETECTOR_DETECT,
                    DetectRequest(image=Image.from_array(RGB)),
                    DetectReply,
                )
            assert err.value.code == ErrorCode.INTERNAL and "boom" in err.value.message
    finally:
        svc.close()
