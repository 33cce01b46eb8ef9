"""``grasp bench faults``: the fault matrix, run on a stack of its own with real-time pacing.

For each of sim, detector, angle, planner and router, with SIGKILL and with SIGSTOP (resumed
after ``--resume-after`` s), the fault is injected mid-pick into ``grasp pick
parallelepiped`` (the real CLI, as a subprocess): ``--at`` s in, or for the detector and the
angle service as the second look begins (``--strike stage``, the default; see STRIKE_STAGE). Recorded per case: whether the CLI
returned, after how many seconds, its exit code and error; how far the arm moved after the
CLI returned (largest joint change, rad or m, read from the sim: right after the return,
then again after the resume); whether the supervised stack healed without help and whether
the next pick succeeded. Then two detector replicas with one frozen, and, where this machine
allows network namespaces, the detector and the sim behind a veth link cut for 3 s.

The stack's hung-service timeout defaults to 30 s here (8 s in ``grasp-stack``), so a frozen
process is resumed before it would be killed and the resume itself is exercised.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import suppress
from dataclasses import dataclass, field

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CaptureRequest,
    Frame,
    PickProgress,
    ResetRequest,
    RobotState,
    SceneReply,
    TraceReply,
    TraceRequest,
    decode,
)
from grasp_ops.health import State, probe_service
from grasp_ops.launch import free_port
from grasp_ops.stack import Policy, Stack
from grasp_runtime.client import call
from grasp_runtime.config import make_config

TARGETS = ("sim", "detector", "angle", "planner", "router")
# The detector and the angle service are used in the first stages only; at 2.5 s the arm is
# usually approaching already, so they are struck as the second look begins (before its
# detect and angle calls), where the pick still needs them.
STRIKE_STAGE = {"detector": "refine", "angle": "refine"}
SIGNALS = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP}
HANG_S = 30.0  # a CLI that has not returned this long after the fault is a hang
LINK_DOWN_S = 3.0  # how long a network link stays cut


@dataclass
class FaultOptions:
    """``grasp bench faults``: which faults, when, and on what kind of stack (module docstring)."""

    seed: int = 1000
    at: float = 2.5
    strike: str = "stage"
    resume_after: float = 20.0
    targets: list[str] = field(default_factory=lambda: list(TARGETS))
    signals: list[str] = field(default_factory=lambda: list(SIGNALS))
    detector: str = "faster-rcnn"
    hung_after: float = 30.0
    replica_picks: int = 10
    netns: bool = True

    def __post_init__(self) -> None:
        bad = [t for t in self.targets if t not in TARGETS]
        if bad or not self.targets:
            raise ValueError(f"targets {bad or '(none)'}: choose among {', '.join(TARGETS)}")
        bad = [s for s in self.signals if s not in SIGNALS]
        if bad or not self.signals:
            raise ValueError(f"signals {bad or '(none)'}: choose among {', '.join(SIGNALS)}")
        if self.strike not in ("stage", "time"):
            raise ValueError(f"strike {self.strike!r} not one of stage, time")


class Watch:
    """The bench's own view of the bus: robot states (per sim instance) and pick progress."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(make_config(connect=[endpoint], connect_timeout=30))
        self.states: list[tuple[float, RobotState]] = []
        self.stages: list[tuple[float, str]] = []
        self._subs = [
            self.session.declare_subscriber(keys.SIM_STATE, self._on_state),
            self.session.declare_subscriber(keys.PLANNER_PROGRESS, self._on_progress),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        self.states.append((time.monotonic(), decode(sample.payload.to_bytes(), RobotState)))

    def _on_progress(self, sample: zenoh.Sample) -> None:
        p = decode(sample.payload.to_bytes(), PickProgress)
        if p.event == "start":
            self.stages.append((time.monotonic(), p.stage))

    def arm(self, timeout: float = 2.0) -> tuple[np.ndarray, str] | None:
        """The arm now (a capture) and the sim instance, or None if the sim cannot answer."""
        try:
            f = call(self.session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=timeout)
        except BusError:
            return None
        st = self.states[-1][1] if self.states else None
        return np.asarray(f.arm_q), (st.instance if st else "")

    def trace(self, since_wall: float) -> TraceReply | None:
        """The sim's joint trace since a wall-clock time, or None if it cannot answer."""
        try:
            req = TraceRequest(since=since_wall)
            return call(self.session, keys.key("sim", "trace"), req, TraceReply, timeout=5)
        except BusError:
            return None

    def last_state_before(self, t: float) -> RobotState | None:
        """The last state that arrived before monotonic time ``t``."""
        before = [s for tt, s in self.states if tt <= t]
        return before[-1] if before else None

    def stage_at(self, t: float) -> str:
        """The pick stage running at monotonic time ``t``."""
        before = [name for tt, name in self.stages if tt <= t]
        return before[-1] if before else ""

    def close(self) -> None:
        """Close the session."""
        for s in self._subs:
            s.undeclare()
        self.session.close()


def _healthy(session: zenoh.Session, want: dict[str, int], timeout: float) -> float | None:
    """Seconds until every service has ``want[name]`` instances answering health, or None."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        ok = True
        for name, n in want.items():
            rows = probe_service(session, name, timeout=1.5)
            ok = ok and sum(r.state == State.ALIVE for r in rows) >= n
        if ok:
            return time.monotonic() - t0
        time.sleep(0.5)
    return None


def _cli(endpoint: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "grasp_operator", "-e", endpoint, "--json", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _pick(endpoint: str, watch: Watch, seed: int, timeout: float = 120.0) -> tuple[bool, str]:
    try:
        call(watch.session, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply, timeout=10)
    except BusError as err:
        return False, f"reset: {err.message}"
    p = _cli(endpoint, "pick", "parallelepiped")
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()
        return False, "the pick did not return"
    return p.returncode == 0, "" if p.returncode == 0 else (err.strip().splitlines() or [""])[-1]


class Bench:
    """One supervised stack and the cases run on it."""

    def __init__(
        self,
        args: FaultOptions,
        detectors: int = 1,
        wrap=None,
        listen=(),
        hung_after: float | None = None,
    ):
        self.args = args
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.log_dir = tempfile.mkdtemp(prefix="grasp-faults-")
        services = ["sim", *["detector"] * detectors, "angle", "planner"]
        self.want = {"router": 1, "sim": 1, "detector": detectors, "angle": 1, "planner": 1}
        self.stack = Stack(
            self.endpoint,
            services,
            {
                "sim": ["--pace", "realtime", "--rate", "10"],
                "detector": ["--model", args.detector],
            },
            start_router=True,
            log_dir=self.log_dir,
            policy=Policy(hung_after=args.hung_after if hung_after is None else hung_after),
            wrap=wrap or {},
            extra_listen=list(listen),
        )
        self.stack.start(timeout=180)
        self._stop = threading.Event()
        self._sup = threading.Thread(target=self._supervise, daemon=True)
        self._sup.start()
        self.watch = Watch(self.endpoint)
        if _healthy(self.watch.session, self.want, 120) is None:
            raise BusError(ErrorCode.TIMEOUT, "the fault bench's stack did not become healthy")

    def _supervise(self) -> None:
        while not self._stop.wait(0.2):
            self.stack.supervise()

    def pid(self, name: str) -> int:
        """The current pid of the first child of that name."""
        c = next(c for c in self.stack.children if c.name == name and c.pid is not None)
        return c.pid

    def case(self, target: str, sig: str, seed: int, fault=None, resume=None) -> dict:
        """Inject one fault mid-pick and record what happened (see the module docstring)."""
        a, w = self.args, self.watch
        call(w.session, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply, timeout=10)
        n_stages = len(w.stages)
        t_cli = time.monotonic()
        cli = _cli(self.endpoint, "pick", "parallelepiped")
        stage = STRIKE_STAGE.get(target) if a.strike == "stage" else None
        if stage is not None:
            while not any(name == stage for _, name in w.stages[n_stages:]):
                if cli.poll() is not None or time.monotonic() - t_cli > 60:
                    break
                time.sleep(0.01)
        else:
            time.sleep(a.at)
        pid = None
        if fault is None:
            pid = self.pid(target)
            os.kill(pid, SIGNALS[sig])
        else:
            fault()
        t_fault = time.monotonic()
        out = {
            "target": target,
            "signal": sig,
            "fault_after_s": round(t_fault - t_cli, 2),
            "stage_at_fault": w.stage_at(t_fault),
        }
        try:
            stdout, stderr = cli.communicate(timeout=HANG_S)
            returned = True
        except subprocess.TimeoutExpired:
            cli.kill()
            stdout, stderr = cli.communicate()
            returned = False
        t_ret, t_ret_wall = time.monotonic(), time.time()
        state_ret = w.last_state_before(t_ret)
        try:
            res = json.loads(stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            res = {}
        out.update(
            returned=returned,
            return_s=round(t_ret - t_fault, 3),
            exit_code=cli.returncode,
            pick_success=bool(res.get("success")),
            error=(res.get("error") or {}).get("message")
            or (stderr.strip().splitlines() or [""])[-1],
        )
        t_watch = t_ret  # the arm is watched for 3 s after this (the return, or the resume)
        if sig == "STOP" or resume is not None:
            held = LINK_DOWN_S if sig == "LINK" else a.resume_after
            time.sleep(max(0.0, held - (time.monotonic() - t_fault)))
            t_watch = time.monotonic()
            if resume is not None:
                resume()
            else:
                with suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
        # healthy again: from the fault until every service answers health (a crash is
        # restarted by the stack on its own; a frozen one must come back after the resume)
        healed = _healthy(w.session, self.want, 120) is not None
        healthy_after = time.monotonic() - t_fault
        time.sleep(max(0.0, 3.0 - (time.monotonic() - t_watch)))  # watch the arm a while
        out.update(self._motion(w, t_ret_wall, state_ret))
        out.update(healed=healed, healthy_after_s=round(healthy_after, 1) if healed else None)
        ok, why = _pick(self.endpoint, w, seed + 500)
        out.update(next_pick_ok=ok, next_pick_error=why)
        return out

    @staticmethod
    def _motion(w: Watch, t_ret_wall: float, state_ret: RobotState | None) -> dict:
        """Largest joint change after the CLI returned, from the sim's own step trace.

        The trace has the arm at every control step with wall stamps, so the arm at the
        return is the last step before it, and every step after it counts (a burst after a
        resume, too). A sim that was restarted is a new instance: the old one, which held the
        arm, can no longer move it.
        """
        tr = w.trace(0.0)
        if tr is None:
            return {"motion_after_return_rad": None, "sim_restarted": None}
        if state_ret is not None and tr.instance != state_ret.instance:
            return {"motion_after_return_rad": 0.0, "sim_restarted": True}
        stamps = np.asarray(tr.stamps)
        if not len(stamps):
            return {"motion_after_return_rad": 0.0, "sim_restarted": False}
        q = np.asarray(tr.q)
        before = np.flatnonzero(stamps <= t_ret_wall)
        q_ret = q[before[-1]] if len(before) else np.asarray(state_ret.q if state_ret else q[0])
        after = q[stamps > t_ret_wall]
        moved = float(np.abs(after - q_ret).max()) if len(after) else 0.0
        return {
            "motion_after_return_rad": round(moved, 5),
            "sim_restarted": False,
            "steps_after_return": int(len(after)),
        }

    def close(self) -> None:
        """Stop everything this bench started."""
        self._stop.set()
        self._sup.join(timeout=5)
        self.watch.close()
        self.stack.stop()


def _summary(cases: list[dict], replica: dict | None, netns: dict) -> dict:
    def motion(c):
        return c["motion_after_return_rad"] or 0.0

    kills = [c for c in cases if c["signal"] == "KILL"]
    return {
        "cases": cases,
        "replicas": replica,
        "netns": netns,
        "max_return_s": max(c["return_s"] for c in cases),
        "max_motion_after_return_rad": max(motion(c) for c in cases),
        "hangs": sum(not c["returned"] for c in cases),
        "healed_all": all(c["healed"] for c in cases),
        "healed_all_kill": all(c["healed"] for c in kills),
        "next_pick_ok_all": all(c["next_pick_ok"] for c in cases),
    }


def _replicas(args: FaultOptions) -> dict:
    """Two detector replicas, one frozen for the whole run: every pick must still succeed.

    The stack does not kill hung services here (it would replace the frozen replica after
    30 s): this case is about failover between replicas, not about healing.
    """
    b = Bench(args, detectors=2, hung_after=0)
    try:
        frozen = b.pid("detector")
        os.kill(frozen, signal.SIGSTOP)
        results, t0 = [], time.monotonic()
        for k in range(args.replica_picks):
            t = time.monotonic()
            ok, why = _pick(b.endpoint, b.watch, args.seed + 2000 + k)
            results.append({"ok": ok, "error": why, "seconds": round(time.monotonic() - t, 2)})
        with suppress(ProcessLookupError):
            os.kill(frozen, signal.SIGCONT)
        return {
            "picks": len(results),
            "succeeded": sum(r["ok"] for r in results),
            "seconds": round(time.monotonic() - t0, 1),
            "per_pick": results,
        }
    finally:
        b.close()


def _netns_cases(args: FaultOptions) -> dict:
    """The detector, then the sim, behind a veth link that is cut for 3 s mid-pick."""
    from grasp_operator.bench.netns import NetnsLink, available

    ok, why = available()
    if not ok:
        return {"available": False, "why": why, "cases": []}
    out = []
    for inside in ("detector", "sim"):
        with NetnsLink() as link:
            b = None
            try:
                b = Bench(args, wrap={inside: link.argv([])}, listen=[link.host_addr])
                out.append(
                    b.case(
                        inside,
                        "LINK",
                        args.seed + 3000 + len(out),
                        fault=link.cut,
                        resume=lambda link=link: link.restore(),
                    )
                )
            finally:
                if b is not None:
                    b.close()
    return {"available": True, "why": "", "cases": out}


def bench_faults(args: FaultOptions) -> dict:
    """Run the whole matrix; every process it started is stopped by pid at the end."""
    targets, sigs = args.targets, args.signals
    cases = []
    b = Bench(args)
    try:
        for i, target in enumerate(targets):
            for j, sig in enumerate(sigs):
                seed = args.seed + 10 * i + j
                print(f"fault {target} SIG{sig} ...", file=sys.stderr, flush=True)
                cases.append(b.case(target, sig, seed))
                print(f"  {json.dumps(cases[-1])}", file=sys.stderr, flush=True)
    finally:
        b.close()
    replica = _replicas(args) if args.replica_picks > 0 else None
    netns = _netns_cases(args) if args.netns else {"available": None, "why": "--no-netns"}
    return _summary(cases, replica, netns)
