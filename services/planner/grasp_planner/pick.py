"""The pick, stage by stage, over the bus: look, detect, locate, (angle), refine, grasp, verify.

Each stage is timed and reported. Any failure (an error reply, a timeout, zero replies, the
object not in view, out of reach, nothing held) ends the pick with a clear error that names
the stage and the service at fault; the arm is told to stop before the failure is reported.
Every motion is leased (grasp_bus.motion) by this planner and by the requester, so the sim
stops the arm by itself if either goes, even when the stop is lost. A pick succeeds only when
every stage it ran succeeded, place included.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.client import call, call_retry
from grasp_bus.crops import square_crop
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.grasping import APPROACH_Z, LIFT, grasp_height, grasp_yaw, lift_for_height
from grasp_bus.kinematics import Scara
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    CaptureRequest,
    Detection,
    DetectReply,
    DetectRequest,
    ErrorInfo,
    ExecuteReply,
    ExecuteRequest,
    Frame,
    GraspRequest,
    GraspResult,
    GripperReply,
    GripperRequest,
    Image,
    PickProgress,
    ResetRequest,
    RobotDescription,
    SceneReply,
    Stage,
    StopReply,
    StopRequest,
    encode,
)
from grasp_bus.motion import MotionCaller
from grasp_bus.presence import presence_of
from grasp_planner.camera import image_angle_to_yaw, pixel_to_plane, world_to_pixel
from grasp_planner.trajectory import Limits, Plan, hold, plan

log = logging.getLogger("grasp-planner")

REFINE_Z = 0.26  # TCP height of the second look, camera straight above the object
MIN_SCORE = 0.5


class Timeouts:
    """Per-call timeouts (s). A dead detector is noticed within ``detect``."""

    sim = 10.0
    detect = 3.0
    angle = 3.0
    motion_margin = 10.0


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

    # --- bus calls ---------------------------------------------------------------------------

    def _sim(self, resource: str, req: object, typ: type, timeout: float | None = None):
        return call_retry(
            self.session,
            keys.key("sim", resource),
            req,
            typ,
            timeout=timeout or self.t.sim,
            startup=1.0,
        )

    def _execute(self, p: Plan) -> ExecuteReply:
        self._requester_present()
        req = ExecuteRequest(points=p.points.tolist(), dt=p.dt)
        timeout = p.duration + self.t.motion_margin
        return self.motion.execute(req, timeout, on_behalf_of=[self._requester])

    def _gripper(self, command: str) -> GripperReply:
        self._requester_present()
        req = GripperRequest(command=command)
        return self.motion.gripper(req, self.t.sim, on_behalf_of=[self._requester])

    def _requester_present(self) -> None:
        """No new motion for a requester that has gone (the sim checks this too)."""
        if self._requester and not self.presence.is_alive(self._requester):
            raise BusError(
                ErrorCode.FAILED,
                f"the requester {self._requester} went away; no further motion",
                service="requester",
            )

    def _detect(self, frame: Frame) -> DetectReply:
        return call_retry(
            self.session,
            keys.DETECTOR_DETECT,
            DetectRequest(image=frame.image, seq=frame.seq),
            DetectReply,
            timeout=self.t.detect,
            startup=1.0,
        )

    def _angle(self, frame: Frame, box: list[float]) -> AngleReply:
        crop = square_crop(frame.image.to_array(), box)
        return call_retry(
            self.session,
            keys.ANGLE_ESTIMATE,
            AngleRequest(image=Image.from_array(crop), input="rgb"),
            AngleReply,
            timeout=self.t.angle,
            startup=1.0,
        )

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
            return self._pick(req)
        finally:
            self._current = None
            self._requester = ""
            self._busy.release()

    def _pick(self, req: GraspRequest) -> GraspResult:
        t0 = time.monotonic()
        stages: list[Stage] = []
        acc = {"plan": 0.0, "perception": 0.0}
        res = GraspResult(
            success=False, object=req.object, gripper=req.gripper or "?", stages=stages
        )

        current = {"stage": ""}

        def publish(name: str, event: str, ok: bool = True, dur: float = 0.0, detail: str = ""):
            msg = PickProgress(
                object=req.object,
                stage=name,
                event=event,
                ok=ok,
                duration_s=dur,
                detail=detail,
                stamp=time.time(),
            )
            with suppress(zenoh.ZError):  # informative only: the result carries the stages too
                self._progress.put(encode(msg))

        @contextmanager
        def stage(name: str) -> Iterator[dict]:
            info = {"detail": ""}
            current["stage"] = name
            publish(name, "start")
            s0 = time.monotonic()
            ok = False
            try:
                yield info
                ok = True
            finally:
                dur = time.monotonic() - s0
                stages.append(Stage(name=name, duration_s=dur, ok=ok, detail=info["detail"]))
                publish(name, "end", ok, dur, info["detail"])

        def timed_plan(q0: np.ndarray, q1: np.ndarray) -> Plan:
            p0 = time.perf_counter()
            try:
                return plan(q0, q1, limits, dt)
            finally:
                acc["plan"] += time.perf_counter() - p0

        def perceive(fn, *a):
            p0 = time.perf_counter()
            try:
                return fn(*a)
            finally:
                acc["perception"] += time.perf_counter() - p0

        try:
            with stage("describe") as st:
                desc = self._sim("robot", None, RobotDescription)
                if req.gripper and req.gripper != desc.gripper:
                    seed = self._sim("capture", CaptureRequest(), Frame).scene_seed
                    self._sim(
                        "reset", ResetRequest(seed=max(seed, 0), gripper=req.gripper), SceneReply
                    )
                    desc = self._sim("robot", None, RobotDescription)
                    st["detail"] = (
                        f"tool change to the {req.gripper}-finger gripper (scene {seed} rebuilt)"
                    )
                params = desc.params
                kin = Scara.from_description(params)
                limits = Limits.from_scara(kin, self.speed)
                dt = desc.control_dt
                res.gripper = desc.gripper
                q_obs = np.asarray(params["observation_pose"], dtype=float)
            with stage("observe") as st:
                frame = self._sim("capture", CaptureRequest(), Frame)
                q = np.asarray(frame.arm_q)
                self._gripper("open")
                if np.abs(q - q_obs).max() > 1e-3:
                    q = np.asarray(self._execute(timed_plan(q, q_obs)).final_q)
                frame = self._sim("capture", CaptureRequest(), Frame)
            with stage("detect") as st:
                dets = perceive(self._detect, frame)
                res.models["detector"] = dets.model
                target = self._choose(dets.detections, req.object)
                st["detail"] = (
                    f"{target.label} {target.score:.2f} at {[round(v) for v in target.box]}"
                )
            z_obj = float(params["objects"][req.object]["rest_z"])
            with stage("locate") as st:
                xy, yaw = self._locate(frame, target, req.object, z_obj, res, perceive)
                q_above = self._reachable(kin, params, req.object, xy, yaw, q)
                st["detail"] = f"({xy[0]:.3f}, {xy[1]:.3f}) m" + (
                    f", yaw {math.degrees(yaw):.1f} deg" if yaw is not None else ""
                )
            if req.refine:
                with stage("refine") as st:
                    q_look = self._look_pose(kin, params, xy, q_above)
                    if q_look is None:
                        st["detail"] = "skipped: no arm pose puts the camera above the object"
                    else:
                        q = np.asarray(self._execute(timed_plan(q, q_look)).final_q)
                        frame = self._sim("capture", CaptureRequest(), Frame)
                        dets = perceive(self._detect, frame)
                        expect = world_to_pixel(frame.camera, np.array([xy[0], xy[1], z_obj]))
                        target = self._choose(dets.detections, req.object, near=expect)
                        xy, yaw = self._locate(frame, target, req.object, z_obj, res, perceive)
                        q_above = self._reachable(kin, params, req.object, xy, yaw, q)
                        st["detail"] = f"({xy[0]:.3f}, {xy[1]:.3f}) m"
            res.position = [float(xy[0]), float(xy[1]), z_obj]
            res.yaw_deg = None if yaw is None else math.degrees(yaw)
            q_grasp = q_above.copy()
            q_grasp[2] = lift_for_height(params, grasp_height(params))
            q_lift = q_grasp.copy()
            q_lift[2] = lift_for_height(params, grasp_height(params) + LIFT)
            with stage("approach"):
                q = np.asarray(self._execute(timed_plan(q, q_above)).final_q)
            with stage("descend"):
                q = np.asarray(self._execute(timed_plan(q, q_grasp)).final_q)
            with stage("close") as st:
                g = self._gripper("close")
                st["detail"] = f"opening {g.opening * 1000:.1f} mm, holds {g.held}"
                if g.held != req.object:
                    raise BusError(
                        ErrorCode.FAILED,
                        f"the gripper closed on {g.held or 'nothing'}, not the {req.object}",
                    )
            with stage("lift"):
                q = np.asarray(self._execute(timed_plan(q, q_lift)).final_q)
            with stage("verify") as st:
                rep = self._execute(hold(q, req.hold_s, dt))
                res.held = rep.held
                st["detail"] = f"holds {rep.held} after {req.hold_s:.1f} s"
                if rep.held != req.object:
                    raise BusError(
                        ErrorCode.FAILED,
                        f"the {req.object} slipped: the gripper "
                        f"holds {rep.held or 'nothing'} after lifting",
                    )
            if req.place_back:
                with stage("place"):
                    q = np.asarray(self._execute(timed_plan(q, q_grasp)).final_q)
                    self._gripper("open")
                    q = np.asarray(self._execute(timed_plan(q, q_above)).final_q)
            res.success = True  # only now: every stage it ran succeeded, place included
        except BusError as err:
            self._stop_arm()
            res.error = _error_info(current["stage"], str(err.code), err.message, err.service)
        except ValueError as err:  # IK / planning failures
            self._stop_arm()
            res.error = _error_info(current["stage"], str(ErrorCode.OUT_OF_LIMITS), str(err), "")
        res.cycle_s = time.monotonic() - t0
        res.plan_ms = acc["plan"] * 1000
        res.compute_ms = (acc["plan"] + acc["perception"]) * 1000
        log.info(
            "pick %s with %s: %s in %.2f s%s",
            req.object,
            res.gripper,
            "ok" if res.success else "FAILED",
            res.cycle_s,
            f" ({res.error.message})" if res.error else "",
        )
        return res

    # --- steps ---------------------------------------------------------------------------------

    @staticmethod
    def _choose(
        dets: list[Detection], name: str, near: tuple[float, float] | None = None
    ) -> Detection:
        cands = [d for d in dets if d.label == name and d.score >= MIN_SCORE]
        if not cands:
            seen = ", ".join(f"{d.label} {d.score:.2f}" for d in dets) or "nothing"
            raise BusError(ErrorCode.NOT_FOUND, f"no {name} in view (the detector saw: {seen})")
        if near is None:
            return max(cands, key=lambda d: d.score)

        def dist(d: Detection) -> float:
            return math.hypot(
                (d.box[0] + d.box[2]) / 2 - near[0], (d.box[1] + d.box[3]) / 2 - near[1]
            )

        return min(cands, key=dist)

    def _locate(
        self, frame: Frame, det: Detection, name: str, z_obj: float, res: GraspResult, perceive
    ) -> tuple[np.ndarray, float | None]:
        u, v = (det.box[0] + det.box[2]) / 2, (det.box[1] + det.box[3]) / 2
        p = pixel_to_plane(frame.camera, u, v, z_obj)
        yaw = None
        if name == "parallelepiped":
            a = perceive(self._angle, frame, det.box)
            res.models["angle"] = a.model
            yaw = image_angle_to_yaw(frame.camera, a.angle_deg)
        return p[:2], yaw

    @staticmethod
    def _reachable(
        kin: Scara, params: dict, name: str, xy: np.ndarray, yaw: float | None, q_ref: np.ndarray
    ) -> np.ndarray:
        tool_yaw, sym = grasp_yaw(params, name, yaw or 0.0)
        try:
            q_above = kin.ik(
                float(xy[0]), float(xy[1]), APPROACH_Z, tool_yaw, yaw_symmetry=sym, q_ref=q_ref
            )
            kin.ik(
                float(xy[0]),
                float(xy[1]),
                grasp_height(params),
                tool_yaw,
                yaw_symmetry=sym,
                q_ref=q_above,
            )
        except ValueError as err:
            raise BusError(
                ErrorCode.OUT_OF_LIMITS,
                f"the {name} at ({xy[0]:.3f}, {xy[1]:.3f}) m is out of reach: {err}",
            ) from None
        return q_above

    @staticmethod
    def _look_pose(
        kin: Scara, params: dict, xy: np.ndarray, q_above: np.ndarray
    ) -> np.ndarray | None:
        """Arm pose with the camera straight above xy at REFINE_Z, tool yaw as for the grasp."""
        off = np.asarray(params["camera_offset_tool"], dtype=float)
        _, _, _, yaw = kin.fk(q_above)
        c, s = math.cos(yaw), math.sin(yaw)
        tcp = np.asarray(xy) - np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
        try:
            return kin.ik(
                float(tcp[0]), float(tcp[1]), REFINE_Z, yaw, yaw_symmetry=2 * math.pi, q_ref=q_above
            )
        except ValueError:
            return None

    def _stop_arm(self) -> None:
        """Cancel any motion before reporting a failure (the lease stops it if this is lost)."""
        try:
            call(self.session, keys.SIM_STOP, StopRequest(), StopReply, timeout=1.0)
        except BusError as err:
            log.warning("could not tell the sim to stop (its motion lease stops it): %s", err)


def _error_info(stage: str, code: str, message: str, service: str) -> ErrorInfo:
    """The failure as the operator reads it: stage, then what happened to whom."""
    where = f"stage {stage}: " if stage else ""
    return ErrorInfo(code=code, message=f"{where}{message}", stage=stage, service=service)
