"""Faults as they happen: real processes killed (SIGKILL) and frozen (SIGSTOP) mid-motion and
mid-pick, and what the arm does afterwards, read from the sim itself.

The sim runs in real time here, so a motion takes as long as it would on a robot. The classic
detector stands in for the Faster R-CNN (the same contract, seconds faster to start).
Where a test waits on a heartbeat or a lease, it allows at least 3x that time (MARGIN) and
the motion it watches lasts longer than that, so a loaded machine does not fail it while
the arm running to its end still would.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CaptureRequest,
    DetectReply,
    DetectRequest,
    Frame,
    GraspRequest,
    GraspResult,
    HealthReply,
    PickProgress,
    ResetRequest,
    RobotState,
    SceneReply,
    decode,
)
from grasp_ops.testing import Proc, start_router, start_service
from grasp_runtime.client import call, call_retry
from grasp_runtime.config import LEASE_MS, make_config
from grasp_runtime.motion import HEARTBEAT_TIMEOUT

PY = sys.executable
OWNER = os.path.join(os.path.dirname(__file__), "motion_owner.py")
MARGIN = 3.0  # a wait on a heartbeat or a lease allows this many times its nominal length
LEASE_S = LEASE_MS / 1000


class States:
    """Every RobotState the sim publishes, with the time it arrived."""

    def __init__(self, session):
        self.items: list[tuple[float, RobotState]] = []
        self._sub = session.declare_subscriber(keys.SIM_STATE, self._on)

    def _on(self, sample):
        self.items.append((time.monotonic(), decode(sample.payload.to_bytes(), RobotState)))

    def last(self) -> RobotState:
        return self.items[-1][1]

    def close(self):
        self._sub.undeclare()


def capture(session) -> Frame:
    return call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)


def start_owner(endpoint, tmp, seconds=4.0) -> Proc:
    p = Proc([PY, OWNER, endpoint, str(seconds)], log_path=os.path.join(tmp, "owner.log"))
    deadline = time.monotonic() + 30
    while "START" not in p.log():
        assert p.alive() and time.monotonic() < deadline, p.log()
        time.sleep(0.05)
    return p


@pytest.fixture
def rt_sim(tmp_path):
    """A router and a real-time sim of this test's own (faults here break them)."""
    endpoint, router = start_router(str(tmp_path / "router.log"))
    sim = start_service(
        "grasp_sim.main", endpoint, "sim", ["--rate", "20", "--pace", "realtime"], str(tmp_path)
    )
    session = zenoh.open(make_config(connect=[endpoint], connect_timeout=10))
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=11), SceneReply, timeout=10)
    states = States(session)
    yield endpoint, router, sim, session, states
    states.close()
    session.close()
    for p in (sim, router):
        os.kill(p.pid, signal.SIGCONT) if p.alive() else None
        p.stop()


def _assert_still(session, seconds=1.0, atol=1e-4):
    q1 = np.array(capture(session).arm_q)
    time.sleep(seconds)
    q2 = np.array(capture(session).arm_q)
    assert np.abs(q2 - q1).max() < atol, f"the arm moved {np.abs(q2 - q1).max():.4f} after the stop"
    return q2


def _wait_fault(states, since: float, within: float) -> float:
    """Seconds from ``since`` to the first published state with a fault (fails after
    ``within``)."""
    deadline = since + within
    while True:
        hit = next((t for t, s in states.items if s.fault and t >= since), None)
        if hit is not None:
            return hit - since
        assert time.monotonic() < deadline, f"no stop within {within:.1f} s"
        time.sleep(0.05)


def test_owner_killed_mid_motion_stops_the_arm_at_once(rt_sim, tmp_path):
    """The owner's token goes with its process: the sim stops at once, and at the latest when
    the heartbeats stop for HEARTBEAT_TIMEOUT. The 10 s motion, killed 2 s in, would still
    be short of its end MARGIN times that later."""
    endpoint, _, _, session, states = rt_sim
    q0 = np.array(capture(session).arm_q)
    owner = start_owner(endpoint, str(tmp_path), seconds=10.0)
    time.sleep(2.0)
    os.kill(owner.pid, signal.SIGKILL)
    killed = time.monotonic()
    took = _wait_fault(states, killed, MARGIN * HEARTBEAT_TIMEOUT)
    q = _assert_still(session)
    assert np.abs(q - q0).max() > 0.02, "the motion never started"
    assert np.abs(q - q0).max() < 0.5, "the motion ran to its end although its owner died"
    st = states.last()
    assert "went away" in st.fault or "no heartbeat" in st.fault, st.fault
    print(f"stopped {took:.2f} s after the kill")
    owner.stop()


def test_owner_frozen_mid_motion_stops_on_missing_heartbeats(rt_sim, tmp_path):
    """A frozen owner keeps its token (within the link lease) but sends no heartbeat: the
    sim stops after HEARTBEAT_TIMEOUT; the 8 s motion outlasts MARGIN times that."""
    endpoint, _, _, session, states = rt_sim
    owner = start_owner(endpoint, str(tmp_path), seconds=8.0)
    time.sleep(1.0)
    os.kill(owner.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        took = _wait_fault(states, frozen, MARGIN * HEARTBEAT_TIMEOUT)
        assert took > 0.5 * HEARTBEAT_TIMEOUT, f"stopped {took:.2f} s in: not on the heartbeat"
        assert "no heartbeat" in states.last().fault, states.last().fault
        _assert_still(session)
    finally:
        os.kill(owner.pid, signal.SIGCONT)
    owner.proc.wait(timeout=20)
    assert "FAILED failed" in owner.log() and "stopped after" in owner.log(), owner.log()
    _assert_still(session, 0.5)


def test_frozen_sim_does_not_finish_the_motion_when_resumed(rt_sim, tmp_path):
    endpoint, _, sim, session, states = rt_sim
    owner = start_owner(endpoint, str(tmp_path), seconds=5.0)
    time.sleep(1.0)
    os.kill(sim.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    before = states.last()
    try:
        owner.proc.wait(timeout=MARGIN * LEASE_S + 10)  # it fails when the sim's lease lapses
        failed_after = time.monotonic() - frozen
        assert "FAILED no_reply" in owner.log() and "grasp-sim" in owner.log(), owner.log()
        assert failed_after < MARGIN * LEASE_S, (
            f"the owner learned of the frozen sim after {failed_after:.1f} s"
        )
        time.sleep(max(0.0, 8 - (time.monotonic() - frozen)))
    finally:
        os.kill(sim.pid, signal.SIGCONT)
    time.sleep(1.0)
    after = capture(session)
    # no burst of the remaining 4 s of trajectory after the resume: at most one state period
    assert after.sim_time - before.sim_time < 0.1, (before.sim_time, after.sim_time)
    assert np.abs(np.array(after.arm_q) - np.array(before.q)).max() < 0.03
    fault = next(s.fault for _, s in reversed(states.items) if s.fault)
    assert "behind its schedule" in fault or "no heartbeat" in fault or "went away" in fault, fault
    _assert_still(session)


def test_router_killed_mid_motion_stops_the_arm_and_the_sim_rejoins(rt_sim, tmp_path):
    endpoint, router, sim, session, states = rt_sim
    owner = start_owner(endpoint, str(tmp_path))
    time.sleep(1.0)
    before = states.last()
    os.kill(router.pid, signal.SIGKILL)
    router.proc.wait()
    time.sleep(2.0)
    port = int(endpoint.rsplit(":", 1)[1])
    new_router = Proc(
        [PY, "-m", "grasp_ops.router", "-l", endpoint], log_path=str(tmp_path / "router2.log")
    )
    try:
        from grasp_ops.testing import wait_port

        wait_port(port)
        after = None
        deadline = time.monotonic() + 20
        while after is None:
            try:
                after = call(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=2)
            except BusError:
                assert time.monotonic() < deadline, "the sim did not rejoin the restarted router"
                time.sleep(0.3)
        assert after.sim_time - before.sim_time < 0.2, "the arm went on moving without a router"
        assert sim.alive()
        _assert_still(session)
    finally:
        new_router.stop()
        owner.stop()


# --- whole picks ------------------------------------------------------------------------------


@pytest.fixture
def pick_stack(tmp_path):
    s = LocalStack(tmp_path, pace="realtime", detector="classic")
    yield s
    s.close()


def _wait_stage(session, name, timeout=60):
    seen = threading.Event()

    def on(sample):
        p = decode(sample.payload.to_bytes(), PickProgress)
        if p.stage == name and p.event == "start":
            seen.set()

    sub = session.declare_subscriber(keys.PLANNER_PROGRESS, on)
    try:
        return seen.wait(timeout)
    finally:
        sub.undeclare()


def test_sim_killed_during_place_is_never_a_success(pick_stack):
    s = pick_stack
    s.reset(3101)
    cli = s.cli("pick", "cylinder")  # place_back by default
    assert _wait_stage(s.session, "place"), "the pick never reached the place stage"
    time.sleep(0.3)  # the arm is putting the object down
    os.kill(s.sim.pid, signal.SIGKILL)
    killed = time.monotonic()
    out, err = cli.communicate(timeout=30)
    assert time.monotonic() - killed < 10
    assert cli.returncode == 1, (out, err)
    res = json.loads(out)
    assert res["success"] is False and res["error"]["stage"] == "place", res
    assert res["error"]["service"] == "grasp-sim" and "went away" in res["error"]["message"]
    assert res["stages"][-1]["name"] == "place" and not res["stages"][-1]["ok"]
    assert "stage place" in err


def test_planner_frozen_mid_pick_fails_fast_and_the_arm_never_moves_again(pick_stack):
    s = pick_stack
    s.reset(3102)
    cli = s.cli("pick", "parallelepiped")
    time.sleep(2.5)
    os.kill(s.planner.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        out, err = cli.communicate(timeout=30)
        returned = time.monotonic()
        assert returned - frozen < 10, f"the CLI returned {returned - frozen:.1f} s after the fault"
        assert cli.returncode == 3 and "grasp-planner" in err and "went away" in err, err
        q_ret = np.array(capture(s.session).arm_q)
        time.sleep(max(0.0, 8 - (time.monotonic() - frozen)))
    finally:
        os.kill(s.planner.pid, signal.SIGCONT)
    time.sleep(3.0)  # the resumed planner must not move the arm for a requester that left
    q_end = np.array(capture(s.session).arm_q)
    assert np.abs(q_end - q_ret).max() <= 0.01, np.abs(q_end - q_ret).max()
    # and the stack is usable again without help
    s.reset(3103)
    r = subprocess.run(
        [PY, "-m", "grasp_operator", "-e", s.endpoint, "pick", "toroid"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr


def test_status_tells_alive_hung_and_absent(pick_stack):
    s = pick_stack

    def status():
        r = subprocess.run(
            [PY, "-m", "grasp_operator", "-e", s.endpoint, "--json", "status"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        return r.returncode, json.loads(r.stdout)

    code, st = status()
    assert code == 0 and st["ok"], st
    assert all(st[n]["state"] == "alive" for n in keys.NEEDED) and st["router"]["state"] == "alive"
    # "hung" needs the frozen detector's token to outlive one `grasp status` (a process start,
    # a connect and a 2 s health wait): this replica's link lease is 12 s, not 3 s
    s.detectors[0].stop()
    det = s.detectors[0] = s.start_detector(None, ["--cfg", "transport/link/tx/lease:12000"])
    code, st = status()
    assert code == 0 and st["ok"], st
    os.kill(det.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        code, st = status()  # within the lease: the token is there, health goes unanswered
        took = time.monotonic() - frozen
        assert code == 1 and st["detector"]["state"] == "hung", (round(took, 1), st)
        assert st["sim"]["state"] == "alive"
    finally:
        os.kill(det.pid, signal.SIGKILL)
        det.proc.wait()
    deadline = time.monotonic() + MARGIN * LEASE_S  # a killed process's link closes at once
    while True:
        code, st = status()
        if st["detector"]["state"] == "absent" or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert code == 1 and st["detector"]["state"] == "absent", st


def test_one_frozen_detector_replica_costs_at_most_one_retry(tmp_path):
    s = LocalStack(tmp_path, pace="realtime", detector="classic", detectors=2)
    try:
        frame = capture(s.session)

        def answered():
            out = {}
            for r in s.session.liveliness().get(keys.alive("detector"), timeout=2):
                if r.ok is None:
                    continue
                i = keys.instance_of(str(r.ok.key_expr))
                h = call(
                    s.session, keys.instance_key("detector", i, keys.HEALTH), None, HealthReply
                )
                out[h.pid] = h.answered
            return [out[p.pid] for p in s.detectors]

        before = answered()
        for _ in range(6):
            call(s.session, keys.DETECTOR_DETECT, DetectRequest.for_frame(frame), DetectReply)
        after = answered()
        work = [a - b - 1 for a, b in zip(after, before, strict=True)]  # minus one health query
        assert sum(work) == 6 and min(work) >= 2, f"queries per replica: {work}"
        os.kill(s.detectors[0].pid, signal.SIGSTOP)
        t0 = time.monotonic()
        for seed in (3201, 3202):
            s.reset(seed)
            res = call(
                s.session,
                keys.PLANNER_GRASP,
                GraspRequest(object="toroid", place_back=False),
                GraspResult,
                timeout=90,
            )
            assert res.success, res.error
        assert time.monotonic() - t0 < 90
    finally:
        s.close()


def test_a_200_mb_query_costs_no_service_memory(pick_stack):
    s = pick_stack

    def rss(pid):
        with open(f"/proc/{pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024

    procs = {"router": s.router, "sim": s.sim, "planner": s.planner, "angle": s.angle}
    procs["detector"] = s.detectors[0]
    before = {n: rss(p.pid) for n, p in procs.items()}
    blob = bytes(200 * 1024 * 1024)
    for k in (keys.PLANNER_GRASP, keys.SIM_EXECUTE, keys.DETECTOR_DETECT, keys.ANGLE_ESTIMATE):
        with pytest.raises(BusError) as e:  # the caller's own check: refused before sending
            call(s.session, k, None, GraspResult, timeout=5, payload=blob)
        assert e.value.code == ErrorCode.PAYLOAD_TOO_LARGE
        # and sent raw, as a client that skips the check would: the bus drops it
        replies = list(s.session.get(k, payload=blob, timeout=5))
        assert all(r.ok is None for r in replies)
    time.sleep(1.0)
    after = {n: rss(p.pid) for n, p in procs.items()}
    grew = {n: round(after[n] - before[n], 1) for n in procs}
    print("RSS growth after 200 MB queries (MB):", json.dumps(grew))
    assert all(v < 20 for v in grew.values()), f"RSS growth in MB: {grew}"
    assert all(p.alive() for p in procs.values())
    s.reset(3301)
    assert capture(s.session).image.width == 224


def test_angle_replicas_share_the_work_and_survive_one_frozen(router, session, tmp_path):
    from grasp_bus.messages import AngleReply, AngleRequest, Image

    procs = [start_service("grasp_angle.main", router, "angle", [], str(tmp_path)) for _ in "ab"]
    try:
        deadline = time.monotonic() + 60  # start_service returns once *an* instance is up
        while len(list(session.liveliness().get(keys.alive("angle"), timeout=1))) < 2:
            assert time.monotonic() < deadline and all(p.alive() for p in procs)
            time.sleep(0.2)
        crop = Image.from_array(np.full((50, 50, 3), 128, np.uint8))
        crop_req = AngleRequest(image=crop, box=[0.0, 0.0, 50.0, 50.0])  # the whole image

        def answered():
            out = {}
            for r in session.liveliness().get(keys.alive("angle"), timeout=2):
                if r.ok is not None:
                    i = keys.instance_of(str(r.ok.key_expr))
                    h = call(session, keys.instance_key("angle", i, keys.HEALTH), None, HealthReply)
                    out[h.pid] = h.answered
            return [out[p.pid] for p in procs]

        before = answered()
        for _ in range(6):
            call(session, keys.ANGLE_ESTIMATE, crop_req, AngleReply, timeout=5)
        work = [a - b - 1 for a, b in zip(answered(), before, strict=True)]
        assert sum(work) == 6 and min(work) >= 2, f"estimates per replica: {work}"
        os.kill(procs[0].pid, signal.SIGSTOP)
        t0 = time.monotonic()
        for _ in range(4):  # at most one costs a timeout; the rest go to the live one
            call(session, keys.ANGLE_ESTIMATE, crop_req, AngleReply, timeout=3)
        assert time.monotonic() - t0 < 3 + 4 * 1.0
    finally:
        for p in procs:
            if p.alive():
                os.kill(p.pid, signal.SIGCONT)
            p.stop()


def test_router_frozen_mid_pick_returns_fast_and_the_arm_stays_still(pick_stack):
    from grasp_bus.messages import TraceReply, TraceRequest

    s = pick_stack
    s.reset(3104)
    cli = s.cli("pick", "parallelepiped")
    time.sleep(2.5)
    os.kill(s.router.pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        out, err = cli.communicate(timeout=30)
        returned, returned_wall = time.monotonic(), time.time()
        assert returned - frozen < 10, f"the CLI returned {returned - frozen:.1f} s after the fault"
        assert cli.returncode == 3 and "lost the connection to the zenoh router" in err, err
        time.sleep(max(0.0, 8 - (time.monotonic() - frozen)))
    finally:
        os.kill(s.router.pid, signal.SIGCONT)
    deadline = time.monotonic() + 20
    while True:  # every service rejoins the resumed router by itself
        try:
            tr = call(s.session, keys.key("sim", "trace"), TraceRequest(), TraceReply, timeout=2)
            break
        except BusError:
            assert time.monotonic() < deadline, "the sim did not rejoin the resumed router"
            time.sleep(0.3)
    stamps, q = np.asarray(tr.stamps), np.asarray(tr.q)
    q_ret = q[stamps <= returned_wall][-1]
    after = q[stamps > returned_wall]
    moved = np.abs(after - q_ret).max() if len(after) else 0.0
    assert moved <= 0.01, f"the arm moved {moved:.4f} after the CLI returned"
    s.reset(3105)
    r = subprocess.run(
        [PY, "-m", "grasp_operator", "-e", s.endpoint, "pick", "toroid"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
