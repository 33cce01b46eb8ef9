"""Secure mode with real processes: TLS + mTLS, user/password and the router's access control.

The stack runs with `grasp certs` files; every refusal the issue lists is tried from a real
client and checked by what the bus and the arm did, not by what a client printed.
"""

import json
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_bus.messages import (
    AuditEntry,
    AuditReply,
    AuditRequest,
    ExecuteRequest,
    GripperRequest,
    RobotDescription,
    RobotState,
    StateRequest,
    StopReply,
    StopRequest,
    decode,
)
from grasp_operator.certs import make_certs
from grasp_robotics.kinematics import min_jerk
from grasp_runtime import security
from grasp_runtime.client import call, call_retry
from grasp_runtime.config import make_config
from grasp_runtime.motion import MotionCaller
from grasp_runtime.presence import declare_client_token


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_certs(d, names=["detector-2"])
    return d


@pytest.fixture(scope="module")
def stack(tmp_path_factory, certs):
    s = LocalStack(tmp_path_factory.mktemp("secure"), secure=str(certs))
    yield s
    s.close()


def _refused(conf: zenoh.Config) -> str:
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError) as e:
        zenoh.open(conf).close()
    assert time.monotonic() - t0 < 10
    return str(e.value)


def _raw(endpoint: str, tls: dict | None = None, usrpwd: dict | None = None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", json.dumps({"client": 3000}))
    c.insert_json5("connect/exit_on_failure", json.dumps({"client": True}))
    if tls:
        c.insert_json5("transport/link/tls", json.dumps(tls))
    if usrpwd:
        c.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    return c


def test_a_pick_of_each_object_succeeds_in_secure_mode(stack):
    for i, obj in enumerate(["cylinder", "parallelepiped", "toroid"]):
        stack.reset(4100 + i)
        res = stack.pick(obj, place_back=False)
        assert res.success, f"{obj}: {res.error}"
        assert stack.lifted(obj) > 0.08


def test_clients_without_the_right_credentials_are_refused(stack, certs, tmp_path):
    ca = str(certs / "ca.pem")
    op = security.Credentials(certs, "operator")
    login = {"user": "operator", "password": op.password()}
    # a CA but no client certificate
    _refused(_raw(stack.endpoint, {"root_ca_certificate": ca, "enable_mtls": True}, login))
    # a certificate from another CA
    other = tmp_path / "other"
    make_certs(other)
    _refused(make_config(connect=[stack.endpoint], connect_timeout=3, secure=str(other)))
    # the right certificate and a wrong password
    wrong = tmp_path / "wrong"
    shutil.copytree(certs, wrong)
    (wrong / "operator.password").write_text("not-the-password\n")
    _refused(make_config(connect=[stack.endpoint], connect_timeout=3, secure=str(wrong)))
    # plain TCP to the TLS port
    _refused(_raw(stack.endpoint.replace("tls/", "tcp/")))
    # and make_config itself refuses a plain endpoint in secure mode
    with pytest.raises(ValueError, match="TLS only"):
        make_config(connect=["tcp/127.0.0.1:7447"], secure=str(certs))


def _state(session) -> RobotState:
    return call_retry(session, keys.SIM_STATE, StateRequest(), RobotState, timeout=5)


def _nudge(session, q0) -> ExecuteRequest:
    desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription, timeout=5)
    q1 = np.array(q0)
    q1[0] += 0.2
    t = np.arange(0, 0.8 + 1e-9, desc.control_dt)
    return ExecuteRequest(points=min_jerk(np.array(q0), q1, t, 0.8).tolist(), dt=desc.control_dt)


def test_the_operator_cannot_move_the_arm_but_can_always_stop_it(stack):
    stack.reset(4200)
    s = stack.session  # the operator identity
    token, owner = declare_client_token(s, "operator")
    mover = MotionCaller(s, owner)
    try:
        q0 = _state(s).q
        with pytest.raises(BusError) as e:
            mover.execute(_nudge(s, q0), 5)
        assert e.value.code == ErrorCode.NO_REPLY and "access control" in e.value.message
        assert e.value.reason == Reason.DENIED  # code branches on the reason, not the text
        with pytest.raises(BusError):
            mover.gripper(GripperRequest(command="close"), 5)
        st = _state(s)
        assert np.allclose(st.q, q0, atol=1e-4) and st.gripper_command == "open"
        assert call(s, keys.SIM_STOP, StopRequest(), StopReply, timeout=5).stopped
    finally:
        mover.close()
        token.undeclare()
    # the same request from the planner's identity moves the arm: the rule is the identity
    with stack.open(identity="planner") as p:
        ptoken, powner = declare_client_token(p, "planner")
        pm = MotionCaller(p, powner)
        try:
            rep = pm.execute(_nudge(p, q0), 10)
            assert rep.final_q[0] == pytest.approx(q0[0] + 0.2, abs=5e-3)
        finally:
            pm.close()
            ptoken.undeclare()


def test_an_impostor_detector_is_never_asked_and_its_token_is_refused(stack):
    asked = []

    def answer(query):
        asked.append(str(query.key_expr))
        with query:
            query.reply_err(b"impostor")

    with stack.open(identity="operator") as evil:
        q1 = evil.declare_queryable("grasp/detector/v$*/**", answer)
        q2 = evil.declare_queryable(keys.instance_space("detector", "fake"), answer)
        tok = evil.liveliness().declare_token(keys.alive("detector", "fake"))
        fake_planner = evil.liveliness().declare_token(keys.alive("planner", "fake"))
        time.sleep(0.5)
        with stack.open(identity="planner") as watcher:
            seen = {
                str(r.ok.key_expr) for r in watcher.liveliness().get("grasp/**", timeout=2) if r.ok
            }
        assert (
            keys.alive("detector", "fake") not in seen and keys.alive("planner", "fake") not in seen
        )
        assert any(k.startswith("grasp/detector/v3/alive/") for k in seen)
        stack.reset(4300)
        res = stack.pick("toroid", place_back=False)
        assert res.success, res.error
        for x in (q1, q2, tok, fake_planner):
            x.undeclare()
    assert asked == []
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "grasp_operator",
            "-e",
            stack.endpoint,
            "--secure",
            stack.secure,
            "--json",
            "status",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "fake" not in r.stdout, r.stdout


def test_frames_from_anyone_but_the_sim_never_reach_a_detector(stack):
    got = []
    with stack.open(identity="detector-2") as det:
        sub = det.declare_subscriber(keys.SIM_FRAME, lambda s: got.append(s.payload.to_bytes()))
        with stack.open(identity="operator") as op, stack.open(identity="planner") as pl:
            time.sleep(0.5)
            for _ in range(5):
                op.put(keys.SIM_FRAME, b"fake from the operator")
                pl.put(keys.SIM_FRAME, b"fake from the planner")
                time.sleep(0.2)
        deadline = time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < deadline:  # the sim streams at 5 Hz
            time.sleep(0.1)
        sub.undeclare()
    assert len(got) >= 3, "no real frames reached the detector identity"
    assert not any(g.startswith(b"fake") for g in got)


def test_the_audit_names_who_may_have_moved_the_arm_and_only_the_sim_writes_it(stack):
    heard = []
    op = stack.session  # the operator identity reads the audit
    sub = op.declare_subscriber(keys.SIM_AUDIT, lambda s: heard.append(s.payload.to_bytes()))
    t0 = time.time()
    with (
        stack.open(identity="planner") as p,
        stack.open(identity="detector-2") as det,
        stack.open(identity="operator") as op2,  # not op: a session hears its own puts
    ):
        ptoken, powner = declare_client_token(p, "planner")
        pm = MotionCaller(p, powner)
        try:
            time.sleep(0.5)
            pm.execute(_nudge(p, _state(p).q), 10)
            for who in (p, det, op2):  # nobody but the sim may write an entry
                who.put(keys.SIM_AUDIT, b"fake entry")
            assert call(op, keys.SIM_STOP, StopRequest(caller="secure test"), StopReply).stopped
        finally:
            pm.close()
            ptoken.undeclare()
        with pytest.raises(BusError) as e:  # and only the operator may read it
            call(det, keys.SIM_AUDIT, AuditRequest(), AuditReply, timeout=2)
        assert e.value.reason in (Reason.DENIED, Reason.NOBODY), e.value
    time.sleep(0.5)
    sub.undeclare()
    entries = call(op, keys.SIM_AUDIT, AuditRequest(since=t0), AuditReply).entries
    assert [e.action for e in entries] == ["execute", "stop"], entries
    run, stop = entries
    assert run.acl == ["planner"] and run.caller == [powner] and run.outcome == "ok"
    assert stop.acl == ["planner", "operator"] and stop.caller == ["secure test"]
    assert stop.session == str(op.zid())
    assert b"fake entry" not in heard
    assert [decode(h, AuditEntry).action for h in heard] == ["execute", "stop"]
    r = subprocess.run(  # and `grasp audit`, as the operator, lists them with the acl
        [sys.executable, "-m", "grasp_operator", "-e", stack.endpoint, "--secure",
         stack.secure, "--json", "audit", "--since", str(time.time() - t0 + 1)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    listed = json.loads(r.stdout)["entries"]
    assert [(e["action"], e["acl"]) for e in listed if e["service"] == "sim"] == [
        ("execute", ["planner"]),
        ("stop", ["planner", "operator"]),
    ]


def test_the_committed_rules_are_the_generated_ones():
    from pathlib import Path

    path = Path(__file__).parents[1] / "docs" / "access_control.json5"
    assert json.loads(path.read_text()) == security.access_control(), (
        "docs/access_control.json5 is stale: regenerate it with "
        "`python -m grasp_runtime.security > docs/access_control.json5`"
    )


def test_the_official_routers_secure_config_serves_tls_clients(certs, tmp_path):
    """zenohd.json5 (compose's router config) is a config zenoh accepts, with the rules on."""
    from grasp_ops.launch import free_port

    port = free_port()
    text = (certs / "zenohd.json5").read_text().replace("/certs/", f"{certs}/")
    text = text.replace("tls/0.0.0.0:7447", f"tls/localhost:{port}")
    router = zenoh.open(zenoh.Config.from_json5(text))
    try:
        ep = f"tls/localhost:{port}"
        with zenoh.open(make_config(connect=[ep], connect_timeout=5, secure=str(certs))) as s:
            assert s.info.routers_zid()
        _refused(_raw(f"tcp/localhost:{port}"))
    finally:
        router.close()


def test_no_private_key_or_password_is_committed():
    from pathlib import Path

    root = Path(__file__).parents[1]
    marker = re.compile(b"-----BEGIN [A-Z ]*" + b"PRIVATE KEY-----")  # split: not itself a hit
    files = subprocess.run(
        ["git", "ls-files"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.split()
    leaked = [
        f
        for f in files
        if (root / f).is_file()
        and (root / f).stat().st_size < 1_000_000
        and marker.search((root / f).read_bytes())
    ]
    assert leaked == [], f"private keys committed: {leaked}"
