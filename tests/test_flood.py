"""A flood of detect queries does not starve the arm (issue 32, item 7).

A secure stack paced in real time (as it runs for real). The operator identity sends 2,000
detect queries as fast as it can (at most IN_FLIGHT at a time, FLOOD_LIMIT_S at most) while
a pick runs; the pick still succeeds, within 25 % of a normal pick measured in the same test
on the same scene. The defence is the detector's arm lane (grasp_detector.lanes): the
planner asks on ``detect-priority``, which only the planner identity may call (checked here
too), is served first with a slot of its own, and shared queries beyond a short queue are
answered ``busy`` at once.
"""

import threading
import time

import pytest
import zenoh
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.errors import BusError, Reason
from grasp_bus.messages import (
    CaptureRequest,
    DetectReply,
    DetectRequest,
    ErrorReply,
    Frame,
    PickProgress,
    decode,
    encode,
)
from grasp_operator.certs import make_certs
from grasp_runtime.client import call, call_retry

SEED = 3103  # a cylinder the two-finger gripper picks
FLOOD = 2000
IN_FLIGHT = 16
FLOOD_LIMIT_S = 60.0
ALLOWED = 1.25  # the bar: within 25 % of a normal pick


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    certs = tmp_path_factory.mktemp("certs")
    make_certs(certs)
    s = LocalStack(tmp_path_factory.mktemp("flood"), pace="realtime", secure=str(certs))
    yield s
    s.close()


class Flood:
    """FLOOD detect queries from one session, IN_FLIGHT at a time, in a thread of its own."""

    def __init__(self, session: zenoh.Session, payload: bytes) -> None:
        self.session, self.payload = session, payload
        self.counts = {"ok": 0, "busy": 0, "other": 0, "timeout": 0}
        self.sent = 0
        self.started = self.ended = 0.0
        self._slots = threading.Semaphore(IN_FLIGHT)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _on_reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            kind = "ok"
        else:
            raw = reply.err.payload.to_bytes()
            try:
                kind = "busy" if decode(raw, ErrorReply).code == "busy" else "other"
            except BusError:
                kind = "timeout" if raw == b"Timeout" else "other"
        with self._lock:
            self.counts[kind] += 1

    def _run(self) -> None:
        self.started = time.monotonic()
        while self.sent < FLOOD and time.monotonic() - self.started < FLOOD_LIMIT_S:
            if not self._slots.acquire(timeout=1.0):
                continue
            self.session.get(
                keys.DETECTOR_DETECT,
                zenoh.handlers.Callback(self._on_reply, self._slots.release),
                payload=self.payload,
                timeout=10.0,
            )
            self.sent += 1
        for _ in range(IN_FLIGHT):  # every query ended
            self._slots.acquire(timeout=15.0)
        self.ended = time.monotonic()

    def answered(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def start(self) -> None:
        self._thread.start()

    def join(self) -> None:
        self._thread.join(FLOOD_LIMIT_S + 20)


def _pick(stack):
    stack.reset(SEED, gripper="two")
    res = stack.pick("cylinder", place_back=False)
    assert res.success, f"{res.error} {[(st.name, st.ok, st.detail) for st in res.stages]}"
    return res


def test_only_the_planner_may_ask_on_the_arms_lane(stack):
    frame = call_retry(stack.session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)
    req = DetectRequest.for_frame(frame)
    assert call(stack.session, keys.DETECTOR_DETECT, req, DetectReply, timeout=5).model
    with pytest.raises(BusError) as err:
        call(stack.session, keys.DETECTOR_DETECT_PRIORITY, req, DetectReply, timeout=3)
    assert err.value.reason == Reason.DENIED, err.value


def test_a_detect_flood_by_the_operator_does_not_starve_the_pick(stack):
    normal = _pick(stack).cycle_s
    frame = call_retry(stack.session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)
    stages: list[tuple[str, str, float]] = []

    def on_progress(sample: zenoh.Sample) -> None:
        m = decode(sample.payload.to_bytes(), PickProgress)
        stages.append((m.stage, m.event, time.monotonic()))

    progress = stack.session.declare_subscriber(keys.PLANNER_PROGRESS, on_progress)
    flooder = stack.open(identity="operator")
    flood = Flood(flooder, encode(DetectRequest.for_frame(frame)))
    try:
        flood.start()
        deadline = time.monotonic() + 20
        while flood.answered() < 50:  # the flood is on before the pick starts
            assert time.monotonic() < deadline, f"the flood did not get going: {flood.counts}"
            time.sleep(0.01)
        res = _pick(stack)
        flooding_until = flood.ended or time.monotonic()
        flood.join()
    finally:
        progress.undeclare()
        flooder.close()
    took = flood.ended - flood.started
    print(
        f"normal pick {normal:.2f} s, flooded {res.cycle_s:.2f} s, flood {flood.counts} in {took:.1f} s"
    )
    assert res.cycle_s <= normal * ALLOWED, (
        f"the flooded pick took {res.cycle_s:.2f} s, over {ALLOWED} x the normal {normal:.2f} s"
    )
    assert flood.sent == FLOOD or flood.ended - flood.started >= FLOOD_LIMIT_S
    assert flood.counts["busy"] > 0 and flood.counts["timeout"] == 0, flood.counts
    detects = [t for name, ev, t in stages if name in ("detect", "refine") and ev == "start"]
    assert detects and detects[0] < flooding_until, "the flood ended before the pick detected"
