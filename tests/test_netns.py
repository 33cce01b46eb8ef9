"""Network faults, as between machines: one service in a network namespace of its own.

The router runs in the root namespace and listens on loopback and on the root end of a veth
pair; one service (the detector, then the sim) runs inside a namespace and reaches the
router only over that link (grasp_operator.bench.netns). The link is cut mid-pick as a pulled
cable would be (``ip link set <end> down``: no RST, no FIN), for CUT_S seconds, then
restored. The pick must fail within 10 s naming the service behind the link, the arm must
stay still, and the service must rejoin by itself so that the next pick succeeds.

Skipped, with the reason, where namespaces cannot be made (not root, no iproute2, no veth).
Every process is stopped by its pid; the namespace and its veth pair are deleted at the end.
"""

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    CaptureRequest,
    Frame,
    PickProgress,
    ResetRequest,
    RobotState,
    SceneReply,
    StateRequest,
    decode,
)
from grasp_operator.bench.netns import NetnsLink, available
from grasp_ops.testing import Proc, free_port, start_service, wait_port
from grasp_runtime.client import call_retry, wait_alive
from grasp_runtime.config import make_config
from grasp_runtime.motion import HEARTBEAT_TIMEOUT

PY = sys.executable
CUT_S = 3.0  # how long the link stays down
FAIL_WITHIN_S = 10.0  # the CLI returns this soon after the cut
REJOIN_WITHIN_S = 15.0  # the service's token is back this soon after the restore
STILL_RAD = 0.01
SIM_CASE_SPEED = 0.2  # planner speed in the sim case (see there)

MODULES = {
    "sim": ("grasp_sim.main", ["--rate", "5", "--pace", "realtime"]),
    "detector": ("grasp_detector.main", ["--model", "classic"]),
    "angle": ("grasp_angle.main", []),
    "planner": ("grasp_planner.main", []),
}


@pytest.fixture(scope="module")
def netns_ok():
    ok, why = available()
    if not ok:
        pytest.skip(f"network-namespace fault cases need namespaces: {why}")


class Tokens:
    """Every PUT/DELETE of a service's liveliness tokens, with the time it arrived."""

    def __init__(self, session, service):
        self.events: list[tuple[float, str, str]] = []
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._sub = session.liveliness().declare_subscriber(
            keys.alive(service), self._on, history=True
        )

    def _on(self, sample):
        with self._lock:
            self.events.append((time.monotonic(), str(sample.kind), str(sample.key_expr)))
            self._changed.notify_all()

    def live(self) -> set[str]:
        out: set[str] = set()
        with self._lock:
            for _, kind, key in self.events:
                (out.add if "PUT" in kind else out.discard)(key)
        return out

    def gone_after(self, t0) -> float | None:
        with self._lock:
            return next((t for t, k, _ in self.events if t >= t0 and "DELETE" in k), None)

    def wait_back(self, t0, timeout) -> float | None:
        """Time a token was put after t0 and is still live, or None after ``timeout``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                puts = [t for t, k, _ in self.events if t >= t0 and "PUT" in k]
            if puts and self.live():
                return puts[-1]
            with self._lock:
                self._changed.wait(0.05)
        return None

    def close(self):
        self._sub.undeclare()


class States:
    """The sim's RobotState stream, with arrival times."""

    def __init__(self, session):
        self.items: list[tuple[float, RobotState]] = []
        self._sub = session.declare_subscriber(keys.SIM_STATE, self._on)

    def _on(self, sample):
        self.items.append((time.monotonic(), decode(sample.payload.to_bytes(), RobotState)))

    def before(self, t) -> RobotState:
        return [s for at, s in self.items if at <= t][-1]

    def close(self):
        self._sub.undeclare()


class NetStack:
    """Router (root namespace), sim, detector, angle, planner; ``inside`` runs in a namespace."""

    def __init__(self, tmp, inside, speed=1.0):
        self.tmp = str(tmp)
        self.inside = inside
        self.procs: dict[str, Proc] = {}
        self.clis: list[subprocess.Popen] = []
        self.session = None
        self.link = NetnsLink()
        try:
            port = free_port()
            self.endpoint = f"tcp/127.0.0.1:{port}"
            self.far_endpoint = f"tcp/{self.link.host_addr}:{port}"
            self.procs["router"] = Proc(
                [PY, "-m", "grasp_ops.router", "-l", self.endpoint, "-l", self.far_endpoint],
                log_path=os.path.join(self.tmp, "router.log"),
            )
            wait_port(port)
            self.session = zenoh.open(make_config(connect=[self.endpoint], connect_timeout=10))
            for name, (module, args) in MODULES.items():
                if name == "planner":
                    args = [*args, "--speed", str(speed)]
                if name == inside:
                    self.procs[name] = self._start_inside(name, module, args)
                else:
                    self.procs[name] = start_service(module, self.endpoint, name, args, self.tmp)
        except BaseException:
            self.close()
            raise

    def _start_inside(self, name, module, args, timeout=90.0) -> Proc:
        """Start ``module`` in the namespace, connected over the link; wait for its token."""
        argv = self.link.argv([PY, "-m", module, "-e", self.far_endpoint, *args])
        proc = Proc(argv, log_path=os.path.join(self.tmp, f"{name}-netns.log"))
        deadline = time.monotonic() + timeout
        while True:
            if not proc.alive():
                raise RuntimeError(f"{module} exited with {proc.proc.returncode}:\n{proc.log()}")
            try:
                wait_alive(self.session, name, timeout=1.0)
                return proc
            except Exception:
                if time.monotonic() > deadline:
                    proc.stop()
                    raise RuntimeError(
                        f"{module} not alive after {timeout} s:\n{proc.log()}"
                    ) from None

    def close(self):
        try:
            if not self.link.is_up():
                self.link.restore()
            for p in self.clis:  # a CLI that never returned: by its own pid
                if p.poll() is None:
                    p.kill()
                    p.communicate()
            if self.session is not None:
                self.session.close()
            for name in ("planner", "angle", "detector", "sim", "router"):
                if name in self.procs:
                    self.procs[name].stop()
        finally:
            self.link.close()

    def reset(self, seed):
        call_retry(self.session, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply, timeout=10)

    def capture(self) -> Frame:
        return call_retry(self.session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10)

    def cli(self, *args):
        p = subprocess.Popen(
            [PY, "-m", "grasp_operator", "-e", self.endpoint, "--json", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.clis.append(p)
        return p

    def pick_ok(self, seed, obj="toroid"):
        self.reset(seed)
        t0 = time.monotonic()
        p = self.cli("pick", obj)
        out, err = p.communicate(timeout=90)
        assert p.returncode == 0, f"pick failed across the link ({p.returncode}):\n{out}\n{err}"
        res = json.loads(out)
        assert res["success"] is True
        res["wall_s"] = time.monotonic() - t0
        return res

    def cut_during(self, stage, cli, delay=0.0) -> dict:
        """Cut the link ``delay`` s after the pick's ``stage`` starts; restore it CUT_S later.

        ``delay`` 0 cuts on Zenoh's thread as the start arrives (before the stage's first
        call goes out); a delay lets the stage's motion reach the sim first, so the cut lands
        mid-motion. Returns the times (monotonic) of the cut, the restore and the CLI's return.
        """
        cut, started = threading.Event(), threading.Event()
        t: dict = {}

        def do_cut():
            try:
                self.link.cut()
            except Exception as err:
                t["error"] = err
            t["cut"] = time.monotonic()
            cut.set()

        def on(sample):
            p = decode(sample.payload.to_bytes(), PickProgress)
            if p.stage == stage and p.event == "start" and not started.is_set():
                started.set()
                if delay <= 0:
                    do_cut()  # here, on Zenoh's thread: the cut lands within ms

        sub = self.session.declare_subscriber(keys.PLANNER_PROGRESS, on)
        try:
            deadline = time.monotonic() + 60
            while not started.wait(0.05):
                assert cli.poll() is None, f"the pick ended before {stage}: {cli.communicate()}"
                assert time.monotonic() < deadline, f"the pick never reached the {stage} stage"
            if delay > 0:
                time.sleep(delay)
                do_cut()
            cut.wait(5)
        finally:
            sub.undeclare()
        if "error" in t:
            raise t["error"]
        while True:
            now = time.monotonic()
            if "returned" not in t and cli.poll() is not None:
                t["returned"] = now
            if "restored" not in t and now >= t["cut"] + CUT_S:
                self.link.restore()
                t["restored"] = time.monotonic()
            if "returned" in t and "restored" in t:
                break
            if now > t["cut"] + FAIL_WITHIN_S + 5:
                break
            time.sleep(0.01)
        if "restored" not in t:
            self.link.restore()
            t["restored"] = time.monotonic()
        return t


def assert_still(stack, report, seconds=1.0) -> np.ndarray:
    q1 = np.array(stack.capture().arm_q)
    time.sleep(seconds)
    q2 = np.array(stack.capture().arm_q)
    moved = float(np.abs(q2 - q1).max())
    report["arm_moved_in_1s_rad"] = round(moved, 5)
    assert moved <= STILL_RAD, f"the arm moved {moved:.4f} rad in {seconds} s after the fault"
    return q2


def _fail_and_report(cli, t, service, report):
    assert "returned" in t, f"the CLI had not returned {FAIL_WITHIN_S + 5:.0f} s after the cut"
    out, err = cli.communicate(timeout=5)
    took = t["returned"] - t["cut"]
    report["cut_to_return_s"] = round(took, 2)
    assert cli.returncode != 0, f"the pick succeeded although the link was cut:\n{out}"
    assert took < FAIL_WITHIN_S, f"the CLI returned {took:.1f} s after the cut"
    assert f"grasp-{service}" in err, f"the error does not name grasp-{service}: {err}"
    return out, err


def _rejoin(tokens, t, report):
    back = tokens.wait_back(t["restored"], REJOIN_WITHIN_S)
    gone = tokens.gone_after(t["cut"])
    report["token_gone_after_cut_s"] = None if gone is None else round(gone - t["cut"], 2)
    assert tokens.live(), f"no token {REJOIN_WITHIN_S:.0f} s after the restore"
    if gone is not None:  # the lease ran out and the session was dropped: it must come back
        assert back is not None and back > gone, "the service did not rejoin by itself"
        report["rejoin_after_restore_s"] = round(back - t["restored"], 2)
    else:
        report["rejoin_after_restore_s"] = 0.0  # the session outlived the cut


def test_detector_behind_a_cut_link(netns_ok, tmp_path, record_property):
    s = NetStack(tmp_path, "detector")
    tokens = Tokens(s.session, "detector")
    report: dict = {}
    try:
        first = s.pick_ok(3103)
        report["pick_across_link_s"] = round(first["wall_s"], 1)
        s.reset(3201)
        cli = s.cli("pick", "toroid")
        t = s.cut_during("detect", cli)
        out, err = _fail_and_report(cli, t, "detector", report)
        res = json.loads(out)
        assert res["error"]["stage"] in ("detect", "refine"), res["error"]
        assert_still(s, report)
        _rejoin(tokens, t, report)
        report["error"] = err.strip()[:200]
        report["pick_after_rejoin_s"] = round(s.pick_ok(3202)["wall_s"], 1)
    finally:
        record_property("netns_detector", report)
        print("netns detector:", json.dumps(report))
        tokens.close()
        s.close()


def test_sim_behind_a_cut_link(netns_ok, tmp_path, record_property):
    # a slower planner: the approach lasts longer than the sim's 1 s heartbeat timeout, so the
    # cut lands mid-motion and it is the sim's lease, not the motion's end, that stops the arm
    s = NetStack(tmp_path, "sim", speed=SIM_CASE_SPEED)
    tokens = Tokens(s.session, "sim")
    states = States(s.session)
    report: dict = {}
    try:
        first = s.pick_ok(3103)
        report["pick_across_link_s"] = round(first["wall_s"], 1)
        approach = next(st["duration_s"] for st in first["stages"] if st["name"] == "approach")
        report["approach_s"] = approach
        # the sim's heartbeat lease stops the arm within about 1 s of the cut; the bound allows
        # 3x that for a loaded machine, and the approach must outlast it (else the motion's
        # own end, not the lease, would stop the arm)
        bound = 3 * HEARTBEAT_TIMEOUT
        assert approach > bound + 0.7, f"the approach ({approach:.2f} s) is too short to cut"
        s.reset(3201)
        cli = s.cli("pick", "toroid")
        # 0.5 s in, so the approach's execute has reached the sim and the arm is moving: cut at
        # the stage's start, the request could be lost with the link and nothing would move
        t = s.cut_during("approach", cli, delay=0.5)
        before = states.before(t["cut"])
        out, err = _fail_and_report(cli, t, "sim", report)
        report["error"] = err.strip()[:200]
        assert json.loads(out)["error"]["stage"] == "approach", out
        _rejoin(tokens, t, report)
        after = s.capture()  # the sim is back: read what the arm did while it was cut off
        # physics runs only inside motions: sim time says how long the motion went on
        ran = after.sim_time - before.sim_time
        report["sim_time_after_cut_s"] = round(ran, 2)
        assert ran < bound, f"the motion ran {ran:.2f} s after the cut (bound {bound} s)"
        q_ret = assert_still(s, report)
        # the state published at the stop crossed the cut link, so it may be lost: ask the
        # sim now (it keeps the last fault until the next motion starts)
        now = call_retry(s.session, keys.SIM_STATE, StateRequest(), RobotState, timeout=5)
        fault = now.fault or next((st.fault for _, st in reversed(states.items) if st.fault), "")
        report["fault"] = fault
        assert "no heartbeat" in fault or "went away" in fault, fault
        time.sleep(1.0)  # and nothing moves it again for a requester that left
        q_end = np.array(s.capture().arm_q)
        report["arm_motion_after_return_rad"] = round(float(np.abs(q_end - q_ret).max()), 4)
        assert np.abs(q_end - q_ret).max() <= STILL_RAD
        report["pick_after_rejoin_s"] = round(s.pick_ok(3202)["wall_s"], 1)
    finally:
        record_property("netns_sim", report)
        print("netns sim:", json.dumps(report))
        states.close()
        tokens.close()
        s.close()
