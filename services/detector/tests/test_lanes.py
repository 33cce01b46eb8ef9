"""The arm's detect lane on a real router: a full shared lane answers busy, the arm is served.

A stub model that blocks on dark images (the "flood") until the test opens its gate, and
answers bright ones (the arm's) at once, so the test decides when the model is busy.
"""

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import Detection, DetectReply, DetectRequest, Image
from grasp_detector.lanes import MAX_WAITING, Lanes
from grasp_detector.service import DetectorService
from grasp_runtime.client import call, call_retry

DARK = np.zeros((224, 224, 3), np.uint8)
BRIGHT = np.full((224, 224, 3), 255, np.uint8)


class GatedModel:
    """Dark images wait for ``gate``; counts how many are inside detect() now."""

    model_id = "gated-v0"

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.inside = 0
        self._lock = threading.Lock()

    def verification(self, camera):
        return "no_camera"

    def detect(self, rgb, score_threshold=None, camera=None):
        with self._lock:
            self.inside += 1
        try:
            if rgb.mean() < 1:
                self.gate.wait(timeout=30)
            return [Detection(label="toroid", score=0.9, box=[1, 2, 3, 4])]
        finally:
            with self._lock:
                self.inside -= 1


def _wait(cond, what, timeout=20.0):
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def _ask(session, key, rgb, timeout=10.0):
    return call(session, key, DetectRequest(image=Image.from_array(rgb)), DetectReply, timeout)


@pytest.fixture
def served(session):
    model = GatedModel()
    svc = DetectorService(session, model, stream=False, workers=2)
    call_retry(session, keys.DETECTOR_DETECT, DetectRequest(image=Image.from_array(BRIGHT)),
               DetectReply)  # fmt: skip  # routes settled
    yield svc, model
    model.gate.set()
    svc.close()


def test_a_flood_fills_the_shared_lane_and_the_arm_still_gets_its_slot(served, session):
    svc, model = served
    pool = ThreadPoolExecutor(max_workers=MAX_WAITING + 1)
    try:
        # one shared inference runs (the lane's only slot of two), MAX_WAITING wait behind it
        flood = [
            pool.submit(_ask, session, keys.DETECTOR_DETECT, DARK) for _ in range(MAX_WAITING + 1)
        ]
        _wait(lambda: model.inside == 1 and svc.lanes._waiting[False] == MAX_WAITING, "the queue")
        t0 = time.monotonic()
        with pytest.raises(BusError) as err:
            _ask(session, keys.DETECTOR_DETECT, DARK)
        assert err.value.code == ErrorCode.BUSY and "saturated" in err.value.message
        assert f"{MAX_WAITING} detect queries already wait" in err.value.message
        assert time.monotonic() - t0 < 1.0  # refused at once, not queued
        # the arm's lane: answered while the shared lane is still blocked
        t0 = time.monotonic()
        rep = _ask(session, keys.DETECTOR_DETECT_PRIORITY, BRIGHT)
        assert rep.detections and time.monotonic() - t0 < 1.0
        assert model.inside == 1 and not any(f.done() for f in flood)
        model.gate.set()
        assert all(f.result(timeout=20).detections for f in flood)
        assert svc.lanes.refused == 1
    finally:
        model.gate.set()
        pool.shutdown(wait=True)


def test_a_waiting_priority_query_goes_before_waiting_shared_ones():
    lanes = Lanes(slots=1, max_waiting=4)
    order: list[str] = []
    held = threading.Event()
    release = threading.Event()

    def run(name: str, priority: bool, hold: bool = False) -> None:
        with lanes.slot(priority):
            order.append(name)
            if hold:
                held.set()
                release.wait(10)

    first = threading.Thread(target=run, args=("first", False, True))
    first.start()
    held.wait(10)
    threads = [threading.Thread(target=run, args=(f"shared{i}", False)) for i in range(3)]
    for t in threads:
        t.start()
    _wait(lambda: lanes._waiting[False] == 3, "three shared waiters")
    arm = threading.Thread(target=run, args=("arm", True))
    arm.start()
    _wait(lambda: lanes._waiting[True] == 1, "the arm waiting")
    release.set()
    for t in [first, arm, *threads]:
        t.join(10)
    assert order[:2] == ["first", "arm"], order


def test_bad_lane_sizes_are_refused():
    with pytest.raises(ValueError, match="slots must be >= 1"):
        Lanes(0)
