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
        self.cameras = []  # the camera of each call, as the service passed it

    def verification(self, camera):
        return "metric" if camera is not None else "no_camera"

    def detect(self, rgb, score_threshold=None, camera=None):
        self.calls += 1
        self.cameras.append(camera)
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


def _camera(fx=200.0, z=0.31, size=(224, 224)):
    w, h = size
    return CameraModel(
        fx=fx, fy=fx, cx=w / 2, cy=h / 2, width=w, height=h, position=[0.3, 0, z],
        rotation=[1, 0, 0, 0, 1, 0, 0, 0, 1],
    )  # fmt: skip


def _frame(seq, rgb=RGB, stamp=None):
    cam = _camera(fx=150.0 + seq)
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


def test_the_camera_reaches_the_detector(service, session):
    """The request's whole camera travels to the detector, the reply says how it was used;
    a camera that cannot have taken the image is refused naming both sizes, and one below
    the table naming its height; the service keeps serving."""
    cam = _camera(fx=321.5)
    rep = call_retry(
        session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(RGB), camera=cam),
        DetectReply,
    )  # fmt: skip
    assert service.detector.cameras[-1] == cam and rep.verification == "metric"
    for bad, text in [
        (_camera(size=(320, 240)), "the camera is 320x240 but the image is 224x224"),
        (_camera(z=-0.2), "must lie in (0, 10.0] m, got -0.2"),
    ]:
        with pytest.raises(BusError) as err:
            call_retry(session, keys.DETECTOR_DETECT,
                       DetectRequest(image=Image.from_array(RGB), camera=bad), DetectReply)  # fmt: skip
        assert err.value.code == ErrorCode.BAD_REQUEST and text in err.value.message
    rep = call_retry(session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(RGB)),
                     DetectReply)  # fmt: skip
    assert service.detector.cameras[-1] is None and rep.verification == "no_camera"


def test_served_detector_with_and_without_the_camera(session, request):
    """The shipped verifier reads crops in metres from the request's camera ("metric"); a
    plain client with only an image still gets boxes, from the Faster R-CNN alone, and the
    reply says so ("no_camera"); the classic detector has no verifier ("none")."""
    from grasp_detector.detect import make_detector

    # torchvision before MuJoCo's EGL context: the other order can crash importing triton
    detector = make_detector("faster-rcnn", tta="none")
    rgb, truth = request.getfixturevalue("render_scene")(7)
    camera = request.getfixturevalue("observation_camera")
    svc = DetectorService(session, detector, stream=False)
    try:
        plain = call_retry(session, keys.DETECTOR_DETECT,
                           DetectRequest(image=Image.from_array(rgb)), DetectReply)  # fmt: skip
        assert plain.verification == "no_camera"
        assert sorted(d.label for d in plain.detections) == sorted(truth), plain.detections
        req = DetectRequest(image=Image.from_array(rgb), camera=camera)
        rep = call_retry(session, keys.DETECTOR_DETECT, req, DetectReply)
        assert rep.verification == "metric"
        assert sorted(d.label for d in rep.detections) == sorted(truth), rep.detections
        assert [d.score for d in rep.detections] != [d.score for d in plain.detections]
    finally:
        svc.close()
    classic = DetectorService(session, make_detector("classic"), stream=False)
    try:
        rep = call_retry(session, keys.DETECTOR_DETECT,
                         DetectRequest(image=Image.from_array(rgb), camera=camera), DetectReply)  # fmt: skip
        assert rep.verification == "none"
    finally:
        classic.close()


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
    # each frame's own camera reached the detector (the fx tells them apart)
    assert [c.fx for c in service.detector.cameras] == [151.0, 152.0, 153.0, 154.0, 155.0]
    assert all(r.verification == "metric" for r in got)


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
        def detect(self, rgb, score_threshold=None, camera=None):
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
