"""The audit of who moved the arm, and oversized requests answered at once (issue 32, 3 and 5).

Real processes: a router, grasp-sim (and for the size refusals also a detector and a
planner), the ``grasp`` CLI and ``grasp record`` as subprocesses.
"""

import datetime as dt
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

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_bus.messages import (
    AuditEntry,
    AuditReply,
    AuditRequest,
    CaptureRequest,
    DetectReply,
    DetectRequest,
    ExecuteRequest,
    Frame,
    GraspRequest,
    GraspResult,
    GripperRequest,
    Image,
    ResetRequest,
    RobotDescription,
    SceneReply,
    StopReply,
    StopRequest,
    decode,
)
from grasp_operator.replay import raw_messages
from grasp_ops.launch import Proc
from grasp_ops.testing import start_service
from grasp_robotics.kinematics import min_jerk
from grasp_runtime.client import call, call_retry
from grasp_runtime.config import make_config
from grasp_runtime.motion import MotionCaller
from grasp_runtime.presence import declare_client_token

PY = sys.executable
MB = 1024 * 1024


@pytest.fixture(scope="module")
def sim(router, tmp_path_factory):
    proc = start_service(
        "grasp_sim.main", router, "sim", ["--rate", "5", "--pace", "fast"],
        str(tmp_path_factory.mktemp("sim")),
    )  # fmt: skip
    yield proc
    proc.stop()


@pytest.fixture
def mover(session):
    token, owner = declare_client_token(session, "operator")
    m = MotionCaller(session, owner)
    yield m, owner
    m.close()
    token.undeclare()


def _small_move(session) -> ExecuteRequest:
    desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription)
    q0 = np.array(call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame).arm_q)
    q1 = q0 + np.array([0.1, 0, 0, 0])
    t = np.arange(0, 0.5 + 1e-9, desc.control_dt)
    return ExecuteRequest(points=min_jerk(q0, q1, t, 0.5).tolist(), dt=desc.control_dt)


def _audit(session, since: float = 0.0) -> list[AuditEntry]:
    return call(session, keys.SIM_AUDIT, AuditRequest(since=since), AuditReply).entries


def test_the_sim_audits_motions_resets_and_stops_with_their_callers(sim, session, mover):
    m, owner = mover
    heard: list[AuditEntry] = []
    sub = session.declare_subscriber(
        keys.SIM_AUDIT, lambda s: heard.append(decode(s.payload.to_bytes(), AuditEntry))
    )
    t0 = time.time()
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=71, caller="test reset"), SceneReply)
    m.execute(_small_move(session), 20)
    m.gripper(GripperRequest(command="close"), 10)
    call(session, keys.SIM_STOP, StopRequest(caller="test stop"), StopReply)
    bad = _small_move(session)
    bad.points[0][0] += 0.5  # does not start where the arm is: refused, and audited as such
    with pytest.raises(BusError):
        m.execute(bad, 10)
    entries = _audit(session, since=t0)
    time.sleep(0.3)
    sub.undeclare()
    assert [e.action for e in entries] == ["reset", "execute", "gripper", "stop", "execute"]
    reset, run, grip, stop, refused = entries
    assert reset.detail == "seed 71" and reset.caller == ["test reset"]
    assert run.caller == [owner] and "points over" in run.detail and run.outcome == "ok"
    assert grip.caller == [owner] and grip.detail.startswith("close")
    assert stop.caller == ["test stop"]
    assert refused.outcome.startswith("out_of_limits: trajectory starts at"), refused.outcome
    zid = str(session.zid())
    assert all(e.session == zid for e in entries), [e.session for e in entries]
    assert all(e.acl == [] for e in entries)  # an open bus: nothing is enforced
    assert all(e.service == "sim" and e.instance == entries[0].instance for e in entries)
    assert [e.action for e in heard] == [e.action for e in entries]  # each one was put too
    # the ring answers ``since`` and ``limit``
    assert call(session, keys.SIM_AUDIT, AuditRequest(since=t0, limit=2), AuditReply).entries == [
        stop,
        refused,
    ]
    assert _audit(session, since=time.time() + 60) == []


def _grasp_cli(router: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [PY, "-m", "grasp_operator", "-e", router, *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_grasp_audit_lists_the_entries_since_a_time(sim, session, router):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=72, caller="cli test"), SceneReply)
    r = _grasp_cli(router, "--json", "audit", "--since", "30")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] and out["instances"]["sim"], out
    mine = [e for e in out["entries"] if e["caller"] == ["cli test"]]
    assert mine and mine[-1]["detail"] == "seed 72" and mine[-1]["action"] == "reset"
    stamps = [e["stamp"] for e in out["entries"]]
    assert stamps == sorted(stamps) and min(stamps) >= time.time() - 60
    later = dt.datetime.now(dt.UTC) + dt.timedelta(minutes=5)
    r = _grasp_cli(router, "--json", "audit", "--since", later.isoformat())
    assert r.returncode == 0 and json.loads(r.stdout)["entries"] == [], r.stderr
    r = _grasp_cli(router, "audit")  # words: one line per entry
    assert r.returncode == 0 and "reset seed 72 by cli test (session " in r.stdout, r.stdout
    r = _grasp_cli(router, "audit", "--since", "yesterday")
    assert r.returncode == 2 and "--since 'yesterday'" in r.stderr


def test_grasp_reset_names_itself_in_the_audit(sim, session, router):
    t0 = time.time()
    r = _grasp_cli(router, "reset", "--seed", "73")
    assert r.returncode == 0, r.stderr
    (entry,) = _audit(session, since=t0)
    assert entry.caller[0].startswith("grasp reset (") and "open bus" in entry.caller[0]
    assert entry.session  # the CLI's own session id


def test_grasp_record_keeps_the_audit_entries(sim, session, router, tmp_path):
    out = tmp_path / "audit.mcap"
    rec = Proc(
        [PY, "-m", "grasp_operator", "-e", router, "record", str(out)],
        log_path=str(tmp_path / "record.log"),
    )
    try:
        deadline = time.monotonic() + 30
        while "recording into" not in rec.log():
            assert rec.alive() and time.monotonic() < deadline, rec.log()
            time.sleep(0.1)
        time.sleep(1.0)
        call_retry(session, keys.SIM_RESET, ResetRequest(seed=74, caller="recorded"), SceneReply)
        time.sleep(1.0)
        os.kill(rec.pid, signal.SIGINT)
        assert rec.proc.wait(timeout=15) == 0, rec.log()
    finally:
        rec.stop()
    found = [
        decode(data, AuditEntry)
        for _, typ, _, data in raw_messages(out, {keys.SIM_AUDIT})
        if typ == "AuditEntry"
    ]
    assert [(e.action, e.detail, e.caller) for e in found] == [("reset", "seed 74", ["recorded"])]


# --- oversized requests: refused before anything is sent, naming the limit, in under 1 s ----


@pytest.fixture(scope="module")
def perception(router, sim, tmp_path_factory):
    """A detector and a planner beside the sim (the planner needs one to start)."""
    tmp = str(tmp_path_factory.mktemp("perception"))
    procs = [start_service("grasp_detector.main", router, "detector", [], tmp)]
    procs.append(start_service("grasp_planner.main", router, "planner", [], tmp))
    yield procs
    for p in procs:
        p.stop()


def _refused_fast(fn, limit: int) -> BusError:
    t0 = time.monotonic()
    with pytest.raises(BusError) as err:
        fn()
    took = time.monotonic() - t0
    assert took < 1.0, f"took {took:.2f} s"
    assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE and err.value.reason == Reason.NOT_SENT
    assert f"exceeds the {limit}-byte limit" in err.value.message, err.value.message
    return err.value


@pytest.mark.parametrize("size", [5 * MB, 50 * MB])
def test_oversized_execute_detect_and_grasp_are_refused_at_once(
    size, sim, perception, session, mover
):
    m, _ = mover
    n = size // 36 + 1  # a point of 4 msgpack floats is 37 bytes
    huge = ExecuteRequest(points=[[0.0, 0.0, 0.0, 0.0]] * n, dt=0.01)
    _refused_fast(lambda: m.execute(huge, 20), limits.request_limit("sim", "execute"))
    side = int((size / 3) ** 0.5) + 1
    img = Image(width=side, height=side, encoding="rgb8", data=bytes(side * side * 3))
    _refused_fast(
        lambda: call(session, keys.DETECTOR_DETECT, DetectRequest(image=img), DetectReply),
        limits.request_limit("detector", "detect"),
    )
    _refused_fast(
        lambda: call(
            session, keys.PLANNER_GRASP, GraspRequest(object="cylinder"), GraspResult,
            timeout=30, payload=bytes(size),
        ),
        limits.request_limit("planner", "grasp"),
    )  # fmt: skip
    for p in [sim, *perception]:
        assert p.alive(), p.log()
    assert call(session, keys.SIM_AUDIT, AuditRequest(limit=1), AuditReply)  # still serving


def test_a_raw_client_over_the_router_limit_gets_silence_until_its_timeout(router, session):
    """What docs/architecture.md "Bounded input" says a raw zenoh client sees.

    The queryable is on another session, so the query must cross the router.
    """
    served = threading.Event()
    server = zenoh.open(make_config(connect=[router], connect_timeout=10))

    def on_query(q):
        served.set()
        with q:
            q.reply(q.key_expr, b"ok")

    qa = server.declare_queryable("probe/raw/**", on_query)
    try:
        time.sleep(0.3)
        assert [r.ok is not None for r in session.get("probe/raw/small", timeout=2)] == [True]
        served.clear()
        t0 = time.monotonic()
        replies = list(session.get("probe/raw/big", payload=bytes(6 * MB), timeout=1.5))
        took = time.monotonic() - t0
        big_served = served.is_set()
        again = [r.ok is not None for r in session.get("probe/raw/small", timeout=2)]
    finally:
        qa.undeclare()
        server.close()
    assert not big_served  # the router dropped it: the queryable never saw it
    assert [r.err.payload.to_bytes() for r in replies if r.err is not None] == [b"Timeout"]
    assert took >= 1.4, took  # the caller waited its whole timeout
    assert again == [True]  # and its link to the router survived
