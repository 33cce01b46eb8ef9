"""The pick, stage by stage, over the bus: look, detect, locate, (angle), refine, grasp, verify.

Each stage is timed and reported. Any failure (an error reply, a timeout, zero replies, the
object not in view, out of reach, nothing held) ends the pick with a clear error that names
the stage and the service at fault; the arm is told to stop before the failure is reported.
Every motion is leased (grasp_runtime.motion) by this planner and by the requester, so the sim
stops the arm by itself if either goes, even when the stop is lost. Every sim call of a pick
goes to the one sim instance it started with (grasp_planner.arm: one pick, one arm). A pick
succeeds only when every stage it ran succeeded, place included.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from contextlib import suppress

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    AngleReply,
    CaptureRequest,
    Detection,
    DetectReply,
    ExecuteReply,
    ExecuteRequest,
    Frame,
    GraspRequest,
    GraspResult,
    GripperEvent,
    GripperReply,
    GripperRequest,
    PickProgress,
    ResetRequest,
    RobotDescription,
    RobotState,
    SceneReply,
    Stage,
    StateRequest,
    StopReply,
    StopRequest,
)
from grasp_planner import perception
from grasp_planner.arm import bind_arm
from grasp_planner.camera import world_to_pixel
from grasp_planner.context import PickRun, Timeouts, error_info
from grasp_planner.decisions import (
    above_pose,
    box_on_table,
    choose,
    grasp_and_lift,
    look_pose,
    world_yaw,
)
from grasp_planner.search import CANDIDATE_SCORE, MAX_LOOKS, candidate_looks, quarter_looks
from grasp_planner.trajectory import Limits, Plan, chain, hold, plan
from grasp_robotics.kinematics import Scara
from grasp_runtime import publish
from grasp_runtime.client import CallCounter, call, call_retry, count_calls
from grasp_runtime.motion import MotionCaller
from grasp_runtime.presence import presence_of

log = logging.getLogger("grasp-planner")

SETTLE_S = 0.1  # the arm rests this long between the parts of a compound motion


class Picker:
    """Runs picks on a session; one at a time (a second request gets ``busy``)."""

    def __init__(
        self,
        session: zenoh.Session,
        owner: str,
        timeouts: Timeouts | None = None,
        speed: float = 1.0,
    ) -> None:
        self.session = session
        self.t = timeouts or Timeouts()
        self.speed = speed
        self.motion = MotionCaller(session, owner)
        self._progress = session.declare_publisher(
            keys.PLANNER_PROGRESS, congestion_control=zenoh.CongestionControl.DROP
        )
        self.presence = presence_of(session)
        self._busy = threading.Lock()
        self._current: tuple[str, float] | None = None
        self._requester = ""  # the liveliness key of whoever asked for the pick running now
        self._arm = ""  # the sim instance the running pick is bound to (grasp_planner.arm)
        self._descs: dict[str, RobotDescription] = {}  # by RobotState.description_hash

    # --- bus calls ---------------------------------------------------------------------------

    def _sim(self, resource: str, req: object, typ: type, timeout: float | None = None):
        return call_retry(
            self.session,
            keys.key("sim", resource),
            req,
            typ,
            timeout=timeout or self.t.sim,
            startup=1.0,
            instance=self._arm,
        )

    def _execute(
        self, p: Plan, gripper: list[GripperEvent] | None = None, capture: str | None = None
    ) -> ExecuteReply:
        """One leased motion; gripper events and a closing capture ride in the same request."""
        self._requester_present()
        req = ExecuteRequest(
            points=p.points.tolist(), dt=p.dt, gripper=gripper or [], capture=capture
        )
        timeout = p.duration + self.t.motion_margin + self.t.gripper * len(req.gripper)
        timeout += self.t.capture if capture else 0.0
        return self.motion.execute(req, timeout, [self._requester], self._arm)

    def _gripper(self, command: str) -> GripperReply:
        self._requester_present()
        req = GripperRequest(command=command)
        return self.motion.gripper(req, self.t.sim, [self._requester], self._arm)

    def _requester_present(self) -> None:
        """No new motion for a requester that has gone (the sim checks this too)."""
        if self._requester and not self.presence.is_alive(self._requester):
            raise BusError(
                ErrorCode.FAILED,
                f"the requester {self._requester} went away; no further motion",
                service="requester",
            )

    def _detect(self, frame: Frame, min_score: float | None = None) -> DetectReply:
        return perception.detect(self.session, frame, self.t.detect, min_score)

    def _angle(self, frame: Frame, box: list[float]) -> AngleReply:
        return perception.angle(self.session, frame, box, self.t.angle)

    # --- the pick ----------------------------------------------------------------------------

    def pick(self, req: GraspRequest) -> GraspResult:
        """One whole pick; never raises for pick failures: they are in the result."""
        if not self._busy.acquire(blocking=False):
            name, since = self._current or ("?", time.monotonic())
            raise BusError(
                ErrorCode.BUSY,
                f"the arm is busy picking the {name} "
                f"(for {time.monotonic() - since:.1f} s); one pick at a time",
            )
        self._current = (req.object, time.monotonic())
        self._requester = req.owner
        try:
            if req.owner and self.presence.wait_alive([req.owner], timeout=1.0):
                raise BusError(
                    ErrorCode.BAD_REQUEST,
                    f"the requester's liveliness token {req.owner} is not on the bus",
                )
            with count_calls() as bus:  # this pick's round trips, not the process's
                return self._run(PickRun(req), bus)
        finally:
            self._current = None
            self._requester = self._arm = ""
            self._busy.release()

    def _run(self, run: PickRun, bus: CallCounter) -> GraspResult:
        """The stages in order; the first failure ends the pick (the arm told to stop first)."""
        req, res = run.req, run.res
        t0 = time.monotonic()
        stages = [
            ("describe", self._describe),
            ("observe", self._observe),
            ("detect", self._detect_target),
            ("locate", self._locate_target),
            *([("refine", self._refine)] if req.refine else []),
            ("approach", self._approach),
            ("close", self._close),
            ("lift", self._lift),
            *([("place", self._place)] if req.place_back else []),
        ]
        try:
            for name, fn in stages:
                self._stage(run, name, fn)
            res.success = True  # only now: every stage it ran succeeded, place included
        except BusError as err:
            self._stop_arm()
            res.error = error_info(run.stage, str(err.code), err.message, err.service)
        except ValueError as err:  # IK / planning failures
            self._stop_arm()
            res.error = error_info(run.stage, str(ErrorCode.OUT_OF_LIMITS), str(err), "")
        res.cycle_s = time.monotonic() - t0
        res.plan_ms = run.plan_s * 1000
        res.compute_ms = (run.plan_s + run.perception_s) * 1000
        res.bus = bus.totals()
        log.info(
            "pick %s with %s: %s in %.2f s%s",
            req.object,
            res.gripper,
            "ok" if res.success else "FAILED",
            res.cycle_s,
            f" ({res.error.message})" if res.error else "",
        )
        return res

    def _stage(self, run: PickRun, name: str, fn) -> None:
        """Run one stage: publish its start and end, time it, record it in the result."""
        run.stage, run.detail = name, ""
        self._publish(run, name, "start")
        s0, ok = time.monotonic(), False
        try:
            fn(run)
            ok = True
        finally:
            dur = time.monotonic() - s0
            run.res.stages.append(Stage(name=name, duration_s=dur, ok=ok, detail=run.detail))
            self._publish(run, name, "end", ok, dur, run.detail)

    def _publish(self, run, name, event, ok=True, dur=0.0, detail="") -> None:
        msg = PickProgress(
            object=run.req.object,
            stage=name,
            event=event,
            ok=ok,
            duration_s=dur,
            detail=detail,
            stamp=time.time(),
        )
        with suppress(zenoh.ZError):  # informative only: the result carries the stages too
            publish.put(self._progress, msg)

    # --- motion and perception helpers -------------------------------------------------------

    def _plan(self, run: PickRun, q0: np.ndarray, q1: np.ndarray) -> Plan:
        """A timed Ruckig plan from ``q0`` to ``q1``."""
        p0 = time.perf_counter()
        try:
            return plan(q0, q1, run.limits, run.dt)
        finally:
            run.plan_s += time.perf_counter() - p0

    def _move(
        self, run: PickRun, p: Plan, gripper: list[GripperEvent] | None = None, look: bool = False
    ) -> ExecuteReply:
        """Execute ``p`` (with its gripper events; a frame at the end if ``look``)."""
        rep = self._execute(p, gripper, "rgb8" if look else None)
        run.q = np.asarray(rep.final_q)
        if look:
            if rep.frame is None:
                raise BusError(ErrorCode.INTERNAL, "the sim sent no frame for a look", "sim")
            run.frame = rep.frame
            run.q = np.asarray(rep.frame.arm_q)
        return rep

    def _look(self, run: PickRun) -> Frame:
        """A frame now, with the camera pose it was taken from."""
        frame = self._sim("capture", CaptureRequest(), Frame)
        run.q = np.asarray(frame.arm_q)
        run.frame = frame
        return frame

    def _perceive(self, run: PickRun, fn, *a):
        p0 = time.perf_counter()
        try:
            return fn(*a)
        finally:
            run.perception_s += time.perf_counter() - p0

    def _where(self, run: PickRun, frame: Frame, det: Detection) -> None:
        """Position (and, for the parallelepiped, yaw) of the chosen detection."""
        run.xy = box_on_table(frame.camera, det, run.z_obj)
        run.yaw = None
        if run.req.object == "parallelepiped":
            a = self._perceive(run, self._angle, frame, det.box)
            run.res.models["angle"] = a.model
            run.yaw = world_yaw(frame.camera, a.angle_deg)
        run.q_above = above_pose(run.kin, run.desc, run.req.object, run.xy, run.yaw, run.q)

    # --- the stages ---------------------------------------------------------------------------

    def _describe(self, run: PickRun) -> None:
        """The robot's state, and its description (fetched only when its hash is new)."""
        req = run.req
        self._arm = bind_arm(self.presence)  # before anything moves: one pick, one arm
        st = self._sim("state", StateRequest(), RobotState)
        if st.instance and st.instance != self._arm:
            raise BusError(ErrorCode.FAILED, f"sim {st.instance} answered for {self._arm}", "sim")
        if req.gripper and req.gripper != st.gripper:
            seed = st.scene_seed
            self._sim("reset", ResetRequest(seed=max(seed, 0), gripper=req.gripper), SceneReply)
            st = self._sim("state", StateRequest(), RobotState)
            run.detail = f"tool change to the {req.gripper}-finger gripper (scene {seed} rebuilt)"
        desc = self._descs.get(st.description_hash) if st.description_hash else None
        if desc is None:
            desc = self._sim("robot", None, RobotDescription)
            if st.description_hash:
                if len(self._descs) >= 8:
                    self._descs.clear()
                self._descs[st.description_hash] = desc
        run.desc, run.state = desc, st
        run.kin = Scara.from_description(desc)
        run.limits = Limits.from_scara(run.kin, self.speed)
        run.dt = desc.control_dt
        run.res.gripper = desc.gripper
        run.z_obj = desc.object(req.object).rest_z

    def _observe(self, run: PickRun) -> None:
        """To the observation pose with the gripper open, and a frame: one request at most."""
        run.q = np.asarray(run.state.q)
        q_obs = np.asarray(run.desc.observation_pose, dtype=float)
        opened = [] if run.state.gripper_command == "open" else [GripperEvent(at=0, command="open")]
        if np.abs(run.q - q_obs).max() > 1e-3:
            self._move(run, self._plan(run, run.q, q_obs), opened, look=True)
        elif opened:
            self._move(run, hold(run.q, 0.0, run.dt), opened, look=True)
        else:
            self._look(run)

    def _detect_target(self, run: PickRun) -> None:
        """The target in the first frame, or else in one of the further looks (search.py)."""
        dets = self._perceive(run, self._detect, run.frame, CANDIDATE_SCORE)
        run.res.models["detector"] = dets.model
        found = ""
        try:
            run.target = choose(dets.detections, run.req.object)
        except BusError as err:
            if err.code != ErrorCode.NOT_FOUND:
                raise
            found = self._search(run, dets.detections, err)
        t = run.target
        run.detail = f"{t.label} {t.score:.2f} at {[round(v) for v in t.box]}{found}"

    def _search(self, run: PickRun, dets: list[Detection], first: BusError) -> str:
        """Look from the weak candidates, then the workspace quarters, until the target shows."""
        name, seen, looked = run.req.object, [], []
        args = (run.kin, run.desc)
        queue = candidate_looks(*args, run.frame.camera, dets, name, run.z_obj, run.q, seen)
        quarters = quarter_looks(*args, run.q)
        while (queue or quarters) and len(looked) < MAX_LOOKS:
            look = queue.pop(0) if queue else quarters.pop(0)
            self._move(run, self._plan(run, run.q, look.q), look=True)
            looked.append(look.describe())
            reply = self._perceive(run, self._detect, run.frame, CANDIDATE_SCORE)
            try:
                run.target = choose(reply.detections, name)
                return f", found on look {len(looked) + 1}, {looked[-1]} m"
            except BusError as err:
                if err.code != ErrorCode.NOT_FOUND:
                    raise
            cam = run.frame.camera
            queue += candidate_looks(*args, cam, reply.detections, name, run.z_obj, run.q, seen)
        raise BusError(
            ErrorCode.NOT_FOUND,
            f"no {name} found from the observation pose nor from {len(looked)} more looks "
            f"({'; '.join(looked) or 'none reachable'}, m); "
            f"first look: {first.message}",
        )

    def _locate_target(self, run: PickRun) -> None:
        self._where(run, run.frame, run.target)
        run.detail = f"({run.xy[0]:.3f}, {run.xy[1]:.3f}) m" + (
            f", yaw {math.degrees(run.yaw):.1f} deg" if run.yaw is not None else ""
        )

    def _refine(self, run: PickRun) -> None:
        q_look = look_pose(run.kin, run.desc, run.xy, run.q_above)
        if q_look is None:
            run.detail = "skipped: no arm pose puts the camera above the object"
            return
        self._move(run, self._plan(run, run.q, q_look), look=True)
        frame = run.frame
        dets = self._perceive(run, self._detect, frame)
        expect = world_to_pixel(frame.camera, np.array([run.xy[0], run.xy[1], run.z_obj]))
        try:
            run.target = choose(dets.detections, run.req.object, near=expect)
        except BusError as err:  # seen before, not from above: keep the first estimate
            if err.code != ErrorCode.NOT_FOUND:
                raise
            run.detail = f"kept the first estimate: {err.message} from above"
            return
        self._where(run, frame, run.target)
        run.detail = f"({run.xy[0]:.3f}, {run.xy[1]:.3f}) m"

    def _approach(self, run: PickRun) -> None:
        """Above the object, settle, then straight down to the grasp pose: one motion."""
        res = run.res
        res.position = [float(run.xy[0]), float(run.xy[1]), run.z_obj]
        res.yaw_deg = None if run.yaw is None else math.degrees(run.yaw)
        run.q_grasp, run.q_lift = grasp_and_lift(run.desc, run.q_above)
        p, _ = chain(
            self._plan(run, run.q, run.q_above),
            hold(run.q_above, SETTLE_S, run.dt),
            self._plan(run, run.q_above, run.q_grasp),
        )
        self._move(run, p)

    def _close(self, run: PickRun) -> None:
        g = self._gripper("close")
        run.detail = f"opening {g.opening * 1000:.1f} mm, holds {g.held}"
        if g.held != run.req.object:
            raise BusError(
                ErrorCode.FAILED,
                f"the gripper closed on {g.held or 'nothing'}, not the {run.req.object}",
            )

    def _lift(self, run: PickRun) -> None:
        """Lift, hold for ``hold_s`` and check the object is still held: one motion."""
        req = run.req
        p, _ = chain(
            self._plan(run, run.q, run.q_lift),
            hold(run.q_lift, SETTLE_S, run.dt),
            hold(run.q_lift, req.hold_s, run.dt),
        )
        rep = self._move(run, p)
        run.res.held = rep.held
        run.detail = f"holds {rep.held} after {req.hold_s:.1f} s"
        if rep.held != req.object:
            raise BusError(
                ErrorCode.FAILED,
                f"the {req.object} slipped: the gripper holds {rep.held or 'nothing'} after lifting",
            )

    def _place(self, run: PickRun) -> None:
        """Down to the grasp pose, settle, release, and back up: one motion."""
        p, starts = chain(
            self._plan(run, run.q, run.q_grasp),
            hold(run.q_grasp, SETTLE_S, run.dt),
            self._plan(run, run.q_grasp, run.q_above),
        )
        self._move(run, p, [GripperEvent(at=starts[2], command="open")])

    def _stop_arm(self) -> None:
        """Cancel any motion before reporting a failure (the lease stops it if this is lost)."""
        if not self._arm:
            return  # not bound to an arm yet: this pick moved nothing
        try:
            call(self.session, keys.SIM_STOP, StopRequest(), StopReply, 1.0, instance=self._arm)
        except BusError as err:
            log.warning("could not tell the sim to stop (its motion lease stops it): %s", err)
