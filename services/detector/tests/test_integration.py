"""grasp-detector as a process on a real router with the sim: detect, stream, swap detectors."""

import threading
import time

import pytest

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import (
    CaptureRequest,
    DetectReply,
    DetectRequest,
    Frame,
    ResetRequest,
    SceneReply,
    decode,
)
from grasp_ops.testing import start_service
from grasp_runtime.client import call, call_retry

OBJECTS = ["cylinder", "parallelepiped", "toroid"]


@pytest.fixture(scope="module")
def sim(router, tmp_path_factory):
    proc = start_service(
        "grasp_sim.main",
        router,
        "sim",
        ["--rate", "10", "--pace", "fast"],
        str(tmp_path_factory.mktemp("sim")),
    )
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return str(tmp_path_factory.mktemp("detector"))


def _scene(session, seed=7):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=seed, objects=OBJECTS), SceneReply)
    return call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)


def _detect(session, frame, retry=False):
    req = DetectRequest.for_frame(frame)
    fn = call_retry if retry else call
    return fn(session, keys.DETECTOR_DETECT, req, DetectReply, timeout=10)


def test_detect_and_stream_on_sim_frames(router, session, sim, tmp):
    det = start_service("grasp_detector.main", router, "detector", ["--stream"], tmp)
    try:
        frame = _scene(session, 7)
        rep = _detect(session, frame, retry=True)
        assert sorted(d.label for d in rep.detections) == OBJECTS, rep
        assert rep.model.startswith("faster-rcnn-compact-") and rep.seq == frame.seq
        got = []
        sub = session.declare_subscriber(
            keys.DETECTOR_DETECTIONS,
            lambda s: got.append(decode(s.payload.to_bytes(), DetectReply)),
        )
        deadline = time.monotonic() + 10
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
        assert len(got) >= 5
        assert all(sorted(d.label for d in r.detections) == OBJECTS for r in got[1:])
        seqs = [r.seq for r in got]
        assert seqs == sorted(seqs) and got[-1].stamp > frame.stamp
    finally:
        det.stop()


def test_swap_to_classic_while_the_stack_runs(router, session, sim, tmp):
    """Stop the Faster R-CNN detector under load, start the classic one: queries keep being
    answered (zero replies in the gap are retried briefly), and the sim is never restarted."""
    sim_pid = sim.pid
    frame = _scene(session, 8)
    req = DetectRequest.for_frame(frame)
    first = start_service("grasp_detector.main", router, "detector", ["--no-stream"], tmp)
    answers, errors = [], []
    stop = threading.Event()

    def client():
        while not stop.is_set():
            try:
                r = call_retry(
                    session, keys.DETECTOR_DETECT, req, DetectReply, timeout=10, startup=30
                )
                answers.append((r.model, sorted(d.label for d in r.detections)))
            except BusError as err:
                errors.append(err)
            time.sleep(0.02)

    thread = threading.Thread(target=client, daemon=True)
    thread.start()
    classic = None
    try:
        _wait(lambda: len(answers) >= 5)
        first.stop()
        classic = start_service(
            "grasp_detector.main", router, "detector", ["--model", "classic", "--no-stream"], tmp
        )
        _wait(lambda: sum(m == "classic-opencv-v1" for m, _ in answers) >= 5)
    finally:
        stop.set()
        thread.join(timeout=15)
        if classic is not None:
            classic.stop()
        first.stop()
    assert not errors, errors
    models = [m for m, _ in answers]
    switch = models.index("classic-opencv-v1")
    assert all(m.startswith("faster-rcnn-") for m in models[:switch])
    assert all(m == "classic-opencv-v1" for m in models[switch:])
    assert all(labels == OBJECTS for _, labels in answers)
    assert sim.alive() and sim.pid == sim_pid  # nothing else restarted


def _wait(cond, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
