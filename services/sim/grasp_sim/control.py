"""The sim's motion side: trajectories, the gripper, stops, leases and the joint trace.

One motion at a time (execute, gripper, reset take ``motion``; a second gets ``busy``). Each
motion is leased (grasp_runtime.motion): the arm is held still, with the reason logged, published
in RobotState.fault and sent back as the error, as soon as an owner's token vanishes,
heartbeats stop, the deadline passes or a real-time motion falls behind its schedule.

An execute may carry gripper events (open or close when the trajectory reaches a point, the
arm holding there until the fingers settle) and a capture (a frame rendered once the arm has
settled at the end): approach-and-descend, place-and-release and move-and-look are each one
request, under one lease.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    ExecuteReply,
    ExecuteRequest,
    Frame,
    GripperReply,
    GripperRequest,
    Heartbeat,
    RobotDescription,
    StopReply,
    StopRequest,
    TraceReply,
    TraceRequest,
    decode,
)
from grasp_runtime.motion import Lease
from grasp_runtime.presence import Presence
from grasp_sim.world import ARM_JOINTS, World

log = logging.getLogger("grasp-sim")

MAX_TRAJECTORY_POINTS = 60_000  # 10 minutes at 100 Hz
LIMIT_TOL = 1e-6
VELOCITY_TOL = 1.10  # a sample-to-sample step may exceed max velocity by 10 %
GRIPPER_MAX_S = 1.5  # sim seconds a gripper command may take to settle
CAPTURE_S = 10.0  # wall seconds a capture may take


class _Run:
    """One running motion: its lease, its clocks and its sample count (for the fault text)."""

    def __init__(self, what: str, lease: Lease, world: World, total: int) -> None:
        self.what, self.lease, self.total, self.done = what, lease, total, 0
        self.t0_wall, self.t0_sim = time.monotonic(), float(world.data.time)


class Motions:
    """Runs the sim's motions on one World under the world lock ``lock``."""

    def __init__(
        self,
        session: zenoh.Session,
        world: World,
        lock: threading.RLock,
        realtime: bool,
        capture: Callable[[str], Frame],
        publish_state: Callable[[], None],
        instance: str,
    ) -> None:
        self.world, self.lock, self.realtime = world, lock, realtime
        self._capture, self._publish_state, self.instance = capture, publish_state, instance
        self.motion = threading.Lock()  # one motion (execute, gripper, reset) at a time
        self.lease: Lease | None = None  # the motion running now
        self.fault = ""  # why the last motion was stopped
        self._trace: deque[tuple[float, list[float]]] = deque(maxlen=6000)  # 60 s at 100 Hz
        self.presence = Presence(session)
        self.presence.on_departure(self._on_departure)
        self._beats = session.declare_subscriber(keys.SIM_HEARTBEAT, self._on_heartbeat)
        self.limits = (np.zeros(4), np.zeros(4), np.zeros(4))

    def describe(self, desc: RobotDescription) -> None:
        """Take the joint limits from the (new) description."""
        by_name = {j.name: j for j in desc.joints}
        js = [by_name[n] for n in ARM_JOINTS]
        self.limits = (
            np.array([j.lower for j in js]),
            np.array([j.upper for j in js]),
            np.array([j.max_velocity for j in js]),
        )

    def take(self, what: str) -> None:
        """Claim the arm for ``what`` or say it is busy (release with ``motion.release()``)."""
        if not self.motion.acquire(blocking=False):
            raise BusError(ErrorCode.BUSY, f"cannot {what}: the arm is executing another command")

    @contextmanager
    def _claimed(self, what: str) -> Iterator[None]:
        """The arm for one leased motion; the lease and the arm are given back however it ends."""
        self.take(what)
        try:
            yield
        finally:
            self.lease = None
            self.motion.release()

    # --- leases ------------------------------------------------------------------------------

    def _on_departure(self, token: str) -> None:
        lease = self.lease
        if lease is not None:
            lease.owner_gone(token)

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        lease = self.lease
        if lease is None:
            return
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except BusError:
            return
        if beat.motion_id == lease.motion_id:
            lease.beat()

    def _start(self, what: str, req: ExecuteRequest | GripperRequest, duration: float, total: int):
        """Refuse a motion whose owners are not on the bus; else make it the current lease."""
        missing = self.presence.wait_alive(req.owner, timeout=1.0)
        if missing:
            raise BusError(
                ErrorCode.FAILED,
                f"refusing to {what}: its owner {', '.join(missing)} is not alive on the bus",
            )
        self.lease = Lease(req.owner, req.motion_id, req.heartbeat_timeout, duration)
        self.fault = ""
        return _Run(what, self.lease, self.world, total)

    def _check(self, run: _Run) -> None:
        """Hold the arm where it is and raise, if the lease says the motion must stop."""
        behind = 0.0
        if self.realtime:
            behind = (time.monotonic() - run.t0_wall) - (float(self.world.data.time) - run.t0_sim)
        reason = run.lease.check(behind)
        if not reason:
            return
        with self.lock:
            q = self.world.arm_q()
            self.world.set_arm_target(q)
        elapsed = time.monotonic() - run.lease.started
        self.fault = f"{run.what} stopped after {elapsed:.2f} s: {reason}"
        log.warning(
            "%s (%d/%d samples); holding at %s", self.fault, run.done, run.total, np.round(q, 4)
        )
        self._publish_state()
        raise BusError(
            ErrorCode.FAILED, f"{self.fault}; the arm holds at step {run.done} of {run.total}"
        )

    def _pace(self, run: _Run) -> None:
        if self.realtime:
            ahead = (self.world.data.time - run.t0_sim) - (time.monotonic() - run.t0_wall)
            if ahead > 0:
                time.sleep(ahead)

    # --- trajectories ------------------------------------------------------------------------

    def validate_trajectory(self, req: ExecuteRequest) -> np.ndarray:
        """Check every sample before anything moves; return the points as an (N, 4) array."""
        if list(req.joints) != list(ARM_JOINTS):
            raise BusError(
                ErrorCode.BAD_REQUEST,
                f"joints must be {', '.join(ARM_JOINTS)} in that order, got {req.joints}",
            )
        if len(req.points) > MAX_TRAJECTORY_POINTS:
            raise BusError(
                ErrorCode.PAYLOAD_TOO_LARGE,
                f"trajectory has {len(req.points)} points, at most {MAX_TRAJECTORY_POINTS}",
            )
        pts = np.asarray(req.points, dtype=float)
        lower, upper, vmax = self.limits
        bad = np.argwhere((pts < lower - LIMIT_TOL) | (pts > upper + LIMIT_TOL))
        if len(bad):
            i, j = bad[0]
            raise BusError(
                ErrorCode.OUT_OF_LIMITS,
                f"point {i}: joint {ARM_JOINTS[j]} = {pts[i, j]:.4f} outside "
                f"[{lower[j]:.4f}, {upper[j]:.4f}]",
            )
        with self.lock:
            q0 = self.world.arm_q()
        start_tol = vmax * req.dt * VELOCITY_TOL + 0.01
        jump = np.abs(pts[0] - q0)
        if np.any(jump > start_tol):
            j = int(np.argmax(jump - start_tol))
            raise BusError(
                ErrorCode.OUT_OF_LIMITS,
                f"trajectory starts at {ARM_JOINTS[j]} = {pts[0, j]:.4f} but the arm is at "
                f"{q0[j]:.4f}: the first point must be the current position",
            )
        if len(pts) > 1:
            vel = np.abs(np.diff(pts, axis=0)) / req.dt
            over = np.argwhere(vel > vmax * VELOCITY_TOL)
            if len(over):
                i, j = over[0]
                raise BusError(
                    ErrorCode.OUT_OF_LIMITS,
                    f"points {i}->{i + 1}: joint {ARM_JOINTS[j]} moves at {vel[i, j]:.3f}/s, "
                    f"limit {vmax[j]:.3f}/s",
                )
        return pts

    def on_execute(self, req: ExecuteRequest) -> ExecuteReply:
        """Run a joint trajectory (with its gripper events and capture) under its lease."""
        pts = self.validate_trajectory(req)
        events: dict[int, list[str]] = {}
        for ev in req.gripper:
            events.setdefault(ev.at, []).append(ev.command)
        duration = len(pts) * req.dt + GRIPPER_MAX_S * len(req.gripper)
        with self._claimed("execute"):
            run = self._start("execute", req, duration, len(pts))
            steps_per_point = max(1, round(req.dt / self.world.control_dt))
            err_max = np.zeros(len(ARM_JOINTS))
            grips: list[GripperReply] = []
            for i, p in enumerate(pts):
                grips += [self._actuate(run, cmd) for cmd in events.get(i, ())]
                self._check(run)
                with self.lock:
                    self.world.set_arm_target(p)
                    self.world.step(steps_per_point)
                    q_now = self.world.arm_q()
                    err_max = np.maximum(err_max, np.abs(q_now - p))
                self._trace.append((time.time(), q_now.tolist()))
                run.done = i + 1
                self._pace(run)
            with self.lock:  # let the arm settle on the last point
                self.world.step(max(1, round(0.1 / self.world.control_dt)))
            grips += [self._actuate(run, cmd) for cmd in events.get(len(pts), ())]
            with self.lock:
                final = self.world.arm_q()
                held = self.world.held_object()
                sim_dur = float(self.world.data.time) - run.t0_sim
            frame = self._capture(req.capture) if req.capture else None
            self._publish_state()
            return ExecuteReply(
                samples=len(pts),
                sim_duration=sim_dur,
                wall_duration=time.monotonic() - run.t0_wall,
                final_q=[float(v) for v in final],
                max_tracking_error=[float(v) for v in err_max],
                held=held,
                gripper=grips,
                frame=frame,
            )

    # --- the gripper -------------------------------------------------------------------------

    def _actuate(self, run: _Run, command: str) -> GripperReply:
        """Command the fingers and step (the arm holding) until they settle or time runs out."""
        settled_for, last, t_start = 0, None, float(self.world.data.time)
        with self.lock:
            self.world.set_gripper(command)
        while float(self.world.data.time) - t_start < GRIPPER_MAX_S:
            try:
                self._check(run)
            except BusError:
                with self.lock:
                    self.world.hold_gripper()
                raise
            with self.lock:
                self.world.step(1)
                opening = self.world.gripper_opening()
                q_now = self.world.arm_q()
            self._trace.append((time.time(), q_now.tolist()))
            if last is not None and abs(opening - last) < 1e-5:
                settled_for += 1
                if settled_for >= 10:
                    break
            else:
                settled_for = 0
            last = opening
            self._pace(run)
        with self.lock:
            return GripperReply(
                command=command,
                opening=float(self.world.gripper_opening()),
                held=self.world.held_object(),
            )

    def on_gripper(self, req: GripperRequest) -> GripperReply:
        """Open or close the gripper and wait until the fingers settle."""
        with self._claimed(f"{req.command} the gripper"):
            what = f"gripper {req.command}"
            run = self._start(what, req, GRIPPER_MAX_S, int(GRIPPER_MAX_S / 0.01))
            reply = self._actuate(run, req.command)
            self._publish_state()
            return reply

    # --- stop and trace ----------------------------------------------------------------------

    def on_stop(self, _req: StopRequest) -> StopReply:
        """Stop the motion in progress; the arm holds where it is."""
        lease = self.lease
        if lease is not None:
            lease.fail("stopped by a stop request")
        with self.lock:
            self.world.set_arm_target(self.world.arm_q())
        return StopReply(stopped=True)

    def on_trace(self, req: TraceRequest) -> TraceReply:
        """The joint trace of the motions since ``req.since`` (evaluation only)."""
        rows = [(t, q) for t, q in list(self._trace) if t >= req.since]
        return TraceReply(
            instance=self.instance, stamps=[t for t, _ in rows], q=[q for _, q in rows]
        )

    def close(self, reason: str) -> None:
        """Stop a motion in progress (it holds) and stop listening for leases."""
        lease = self.lease
        if lease is not None:
            lease.fail(reason)
        self._beats.undeclare()
        self.presence.close()
