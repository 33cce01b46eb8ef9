"""grasp-sim as a real process behind a real router: streams, queries and error replies."""

import threading
import time

import msgspec
import numpy as np
import pytest

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CaptureRequest,
    ExecuteReply,
    ExecuteRequest,
    Frame,
    GripperEvent,
    GripperRequest,
    ResetRequest,
    RobotDescription,
    RobotState,
    SceneReply,
    StateRequest,
    TruthReply,
    decode,
)
from grasp_ops.testing import start_service
from grasp_robotics.images import image_to_array
from grasp_robotics.kinematics import min_jerk
from grasp_runtime.client import call, call_retry
from grasp_runtime.motion import MotionCaller
from grasp_runtime.presence import declare_client_token

ARM = ["shoulder", "elbow", "lift", "wrist"]


@pytest.fixture
def mover(session):
    """Leased motions as the planner sends them, owned by this test's token."""
    token, owner = declare_client_token(session, "operator")
    m = MotionCaller(session, owner)
    yield m
    m.close()
    token.undeclare()


@pytest.fixture(scope="module")
def sim(router, tmp_path_factory):
    proc = start_service(
        "grasp_sim.main",
        router,
        "sim",
        ["--rate", "20", "--pace", "fast"],
        str(tmp_path_factory.mktemp("sim")),
    )
    yield proc
    proc.stop()


def capture(session) -> Frame:
    return call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)


def still_serves(session, sim):
    assert sim.alive(), sim.log()
    assert capture(session).image.width == 224


def test_frames_stream(sim, session):
    frames = []
    sub = session.declare_subscriber(
        keys.SIM_FRAME, lambda s: frames.append(decode(s.payload.to_bytes(), Frame))
    )
    deadline = time.monotonic() + 10
    while len(frames) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    assert len(frames) >= 5, "fewer than 5 frames in 10 s"
    f = frames[-1]
    assert (f.image.width, f.image.height, f.image.encoding) == (224, 224, "rgb8")
    assert image_to_array(f.image).std() > 5  # not a blank image
    assert [x.seq for x in frames] == sorted(x.seq for x in frames)
    assert 50 < f.camera.fx < 500 and f.camera.cx == pytest.approx(112)


def test_reset_same_seed_gives_identical_frames(sim, session):
    reps, imgs = [], []
    for seed in (11, 11, 12):
        reps.append(
            call_retry(session, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply, timeout=10)
        )
        imgs.append(capture(session).image.data)
    assert reps[0] == reps[1]
    assert imgs[0] == imgs[1]
    assert imgs[0] != imgs[2]


def test_robot_description_and_truth(sim, session):
    call_retry(
        session, keys.SIM_RESET, ResetRequest(seed=3, gripper="three"), SceneReply, timeout=10
    )
    desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription)
    assert [j.name for j in desc.joints][:4] == ARM and desc.gripper == "three"
    assert all(j.lower < j.upper and j.max_velocity > 0 for j in desc.joints)
    truth = call(session, keys.SIM_TRUTH, None, TruthReply)
    assert {o.name for o in truth.objects} >= {"cylinder", "parallelepiped", "toroid"}


def _small_move(session, d_shoulder=0.15):
    desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription)
    q0 = np.array(capture(session).arm_q)
    q1 = q0.copy()
    q1[0] += d_shoulder
    t = np.arange(0, 1.0 + 1e-9, desc.control_dt)
    pts = min_jerk(q0, q1, t, 1.0)
    return q0, q1, ExecuteRequest(points=pts.tolist(), dt=desc.control_dt)


def test_execute_tracks_a_small_trajectory(sim, session, mover):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=5), SceneReply, timeout=10)
    _, q1, req = _small_move(session)
    rep = mover.execute(req, 20)
    assert rep.samples == len(req.points)
    assert np.allclose(rep.final_q, q1, atol=2e-3)
    assert max(rep.max_tracking_error) < 0.05
    assert np.allclose(capture(session).arm_q, q1, atol=2e-3)


def test_gripper_open_close(sim, session, mover):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=6, gripper="two"), SceneReply, timeout=10)
    closed = mover.gripper(GripperRequest(command="close"), 10)
    opened = mover.gripper(GripperRequest(command="open"), 10)
    assert opened.opening > closed.opening + 0.02 and opened.held is None


def _raw_execute(points, dt=0.01):
    return msgspec.msgpack.encode({"points": points, "dt": dt})


@pytest.mark.parametrize(
    "key,payload,code,text",
    [
        (keys.SIM_EXECUTE, b"\xa5hello", ErrorCode.BAD_REQUEST, "not a valid ExecuteRequest"),
        (keys.key("sim", "execute", "v0"), None, ErrorCode.VERSION_MISMATCH, "speaks v3"),
        (
            keys.SIM_RESET,
            msgspec.msgpack.encode({"seed": 1, "objects": ["banana"]}),
            ErrorCode.BAD_REQUEST,
            "unknown object 'banana'",
        ),
        (
            keys.SIM_RESET,
            msgspec.msgpack.encode({"seed": 1, "gripper": "five"}),
            ErrorCode.BAD_REQUEST,
            "unknown gripper 'five'",
        ),
        (keys.SIM_CAPTURE, b"\x00" * (5 * 1024 * 1024), ErrorCode.PAYLOAD_TOO_LARGE, "exceeds"),
        (
            keys.SIM_GRIPPER,
            msgspec.msgpack.encode({"command": "squeeze"}),
            ErrorCode.BAD_REQUEST,
            "squeeze",
        ),
    ],
)
def test_bad_requests_get_clear_errors(sim, session, key, payload, code, text):
    still_serves(session, sim)
    with pytest.raises(BusError) as e:
        call(session, key, None, SceneReply, timeout=10, payload=payload)
    assert e.value.code == code and text in e.value.message, e.value
    still_serves(session, sim)


def test_nan_and_out_of_limit_trajectories_do_not_move_the_arm(sim, session, mover):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=8), SceneReply, timeout=10)
    desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription)
    q0 = capture(session).arm_q
    nan_pts = [list(q0), [q0[0], float("nan"), q0[2], q0[3]]]
    with pytest.raises(BusError, match="NaN") as e:
        call(session, keys.SIM_EXECUTE, None, ExecuteReply, payload=_raw_execute(nan_pts))
    assert e.value.code == ErrorCode.BAD_REQUEST
    lift = desc.joints[2]
    far = [[q0[0], q0[1], lift.upper + 0.05, q0[3]]]
    with pytest.raises(BusError, match="joint lift") as e:
        mover.execute(ExecuteRequest(points=far, dt=desc.control_dt), 10)
    assert e.value.code == ErrorCode.OUT_OF_LIMITS
    jump = [list(q0), [q0[0] + 1.0, q0[1], q0[2], q0[3]]]
    with pytest.raises(BusError, match="moves at") as e:
        mover.execute(ExecuteRequest(points=jump, dt=desc.control_dt), 10)
    assert np.allclose(capture(session).arm_q, q0, atol=1e-6), "a rejected trajectory moved the arm"
    still_serves(session, sim)


def test_second_motion_while_busy_is_refused(sim, session, mover):
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=9), SceneReply, timeout=10)
    _, _, req = _small_move(session, 0.3)
    req = ExecuteRequest(points=req.points + [req.points[-1]] * 30000, dt=req.dt)  # 5 min of sim
    busy = threading.Event()
    sub = session.declare_subscriber(
        keys.SIM_STATE,
        lambda s: busy.set() if decode(s.payload.to_bytes(), RobotState).busy else None,
    )
    results = []
    t = threading.Thread(target=lambda: results.append(mover.execute(req, 60)))
    t.start()
    assert busy.wait(20), "the sim never reported busy while executing"
    with pytest.raises(BusError) as e:
        mover.gripper(GripperRequest(command="close"), 10)
    t.join()
    sub.undeclare()
    assert e.value.code == ErrorCode.BUSY and "arm is executing" in e.value.message
    assert results and results[0].samples == len(req.points)


def test_compound_motion_moves_grips_and_looks_in_one_request(sim, session, mover):
    """One execute: a move, the gripper closed half-way and opened at the end, then a frame."""
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=7, gripper="two"), SceneReply, timeout=10)
    st0 = call(session, keys.SIM_STATE, StateRequest(), RobotState)
    assert st0.gripper_command == "open" and len(st0.description_hash) == 16
    _, q1, req = _small_move(session)
    half = len(req.points) // 2
    req.gripper = [
        GripperEvent(at=half, command="close"),
        GripperEvent(at=len(req.points), command="open"),
    ]
    req.capture = "rgb8"
    rep = mover.execute(req, 30)
    assert [g.command for g in rep.gripper] == ["close", "open"]
    assert rep.gripper[1].opening > rep.gripper[0].opening + 0.02
    assert rep.sim_duration > len(req.points) * req.dt + 0.1  # the arm waited for the fingers
    assert rep.frame is not None and rep.frame.image.width == 224
    assert np.allclose(rep.frame.arm_q, q1, atol=2e-3)
    st1 = call(session, keys.SIM_STATE, StateRequest(), RobotState)
    assert st1.gripper_command == "open" and st1.description_hash == st0.description_hash
    call_retry(session, keys.SIM_RESET, ResetRequest(seed=7, gripper="three"), SceneReply)
    st2 = call(session, keys.SIM_STATE, StateRequest(), RobotState)
    assert st2.description_hash != st0.description_hash  # another gripper, another description


@pytest.mark.parametrize(
    "events,capture,text",
    [
        ([{"at": 5, "command": "close"}, {"at": 2, "command": "open"}], None, "in order"),
        ([{"at": 10_000, "command": "close"}], None, "within 0.."),
        ([{"at": 0, "command": "squeeze"}], None, "not one of open, close"),
        ([], "png", "capture encoding"),
    ],
)
def test_bad_compound_motions_are_refused(sim, session, mover, events, capture, text):
    _, _, req = _small_move(session)
    req.gripper = [msgspec.convert(e, GripperEvent) for e in events]
    req.capture = capture
    with pytest.raises(BusError) as e:
        mover.execute(req, 10)
    assert e.value.code == ErrorCode.BAD_REQUEST and text in e.value.message
    still_serves(session, sim)


def test_every_put_and_reply_names_its_message_type(sim, session):
    """Generic Zenoh tools can tell a Frame from a RobotState or an error by the encoding."""
    got = {}
    sub = session.declare_subscriber(
        keys.SIM_FRAME, lambda s: got.setdefault("frame", str(s.encoding))
    )
    sub2 = session.declare_subscriber(
        keys.SIM_STATE, lambda s: got.setdefault("state", str(s.encoding))
    )
    deadline = time.monotonic() + 10
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    sub2.undeclare()
    assert got == {
        "frame": "application/msgpack;grasp.v3.Frame",
        "state": "application/msgpack;grasp.v3.RobotState",
    }
    ok = [r.ok for r in session.get(keys.SIM_STATE, timeout=5) if r.ok]
    assert ok and str(ok[0].encoding) == "application/msgpack;grasp.v3.RobotState"
    err = [r.err for r in session.get(keys.key("sim", "nonsense"), timeout=5) if r.err]
    assert err and str(err[0].encoding) == "application/msgpack;grasp.v3.ErrorReply"
