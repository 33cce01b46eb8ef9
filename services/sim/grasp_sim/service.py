"""grasp-sim on the bus: streams frames and state, answers the robot and scene queries.

Queries: robot, reset, capture, state, execute, gripper, truth, trace, stop (and health, as
every service). ``trace`` returns the arm's joints at every control step of the last 60 s of
motion, with wall-clock stamps: how fault tests read what the arm did after a failure.

Motions are leased (grasp_bus.motion): execute and gripper name their owners and carry a
motion id whose heartbeats arrive on grasp/sim/v2/heartbeat. The arm is held still, with the
reason logged, published in RobotState.fault and sent back as the error, as soon as an owner's
token vanishes, heartbeats stop, the deadline passes or a real-time motion falls behind.

Threads: Zenoh callbacks hand queries to grasp_bus.server's pool; one render thread owns the GL
contexts (stream frames and capture requests); physics runs inside execute/gripper requests,
one motion at a time (a second one gets a ``busy`` error). The world lock is held only while
physics steps or a frame is snapshotted, so frames keep streaming during motions.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import deque
from concurrent.futures import Future

import cv2
import msgspec
import numpy as np
import zenoh

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CameraModel,
    CaptureRequest,
    ExecuteReply,
    ExecuteRequest,
    Frame,
    GripperReply,
    GripperRequest,
    Heartbeat,
    Image,
    ObjectPose,
    ResetRequest,
    RobotDescription,
    RobotState,
    SceneReply,
    StateRequest,
    StopReply,
    StopRequest,
    TraceReply,
    TraceRequest,
    TruthReply,
    TruthRequest,
    decode,
    encode,
)
from grasp_bus.motion import Lease
from grasp_bus.presence import Presence
from grasp_bus.server import Handler, Service
from grasp_sim.render import FrameRenderer
from grasp_sim.world import ARM_JOINTS, GRIPPERS, OBJECT_CLASSES, World

log = logging.getLogger("grasp-sim")

MAX_TRAJECTORY_POINTS = 60_000  # 10 minutes at 100 Hz
LIMIT_TOL = 1e-6
VELOCITY_TOL = 1.10  # a sample-to-sample step may exceed max velocity by 10 %


def plain(value: object) -> object:
    """Numpy scalars and arrays (and containers of them) as plain Python, for msgpack."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


class SimService:
    """The simulator service around one World."""

    def __init__(
        self,
        session: zenoh.Session,
        world: World,
        rate: float = 15.0,
        realtime: bool = True,
        width: int = 224,
        height: int = 224,
        stream_encoding: str = "rgb8",
        scene_seed: int = -1,
    ) -> None:
        self.session = session
        self.world = world
        self.rate = rate
        self.realtime = realtime
        self.width, self.height = width, height
        self.stream_encoding = stream_encoding
        self.lock = threading.RLock()  # guards world.model/data
        self.motion = threading.Lock()  # one motion (execute, gripper, reset) at a time
        self._closing = threading.Event()
        self._captures: queue.Queue[tuple[Future, str]] = queue.Queue()
        self._seq = 0
        self._scene_seed = scene_seed
        self.instance = uuid.uuid4().hex[:12]
        self._lease: Lease | None = None  # the motion running now
        self._fault = ""  # why the last motion was stopped
        self._trace: deque[tuple[float, list[float]]] = deque(maxlen=6000)  # 60 s at 100 Hz
        self.presence = Presence(session)
        self.presence.on_departure(self._on_departure)
        self._beats = session.declare_subscriber(keys.SIM_HEARTBEAT, self._on_heartbeat)
        self._desc = world.description()
        self._limits = self._joint_limits()
        self.frame_pub = session.declare_publisher(
            keys.SIM_FRAME, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self.state_pub = session.declare_publisher(
            keys.SIM_STATE, congestion_control=zenoh.CongestionControl.DROP
        )
        self._render_ready = threading.Event()
        self._render_error: BaseException | None = None
        self._render_thread = threading.Thread(
            target=self._render_loop, name="sim-render", daemon=True
        )
        self._render_thread.start()
        if not self._render_ready.wait(60) or self._render_error:
            raise RuntimeError(f"renderer failed to start: {self._render_error}")
        payload = limits.request_limit("sim", "execute")
        self.service = Service(
            session,
            "sim",
            {
                "robot": Handler(TruthRequest, self.on_robot),
                "reset": Handler(ResetRequest, self.on_reset),
                "capture": Handler(CaptureRequest, self.on_capture),
                "execute": Handler(ExecuteRequest, self.on_execute, max_payload=payload),
                "gripper": Handler(GripperRequest, self.on_gripper),
                "truth": Handler(TruthRequest, self.on_truth),
                "trace": Handler(TraceRequest, self.on_trace),
                "state": Handler(StateRequest, lambda _req: self.state()),
                "stop": Handler(StopRequest, self.on_stop),
            },
            instance=self.instance,
        )

    # --- helpers ---------------------------------------------------------------------------

    def _joint_limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        by_name = {j.name: j for j in self._desc.joints}
        js = [by_name[n] for n in ARM_JOINTS]
        return (
            np.array([j.lower for j in js]),
            np.array([j.upper for j in js]),
            np.array([j.max_velocity for j in js]),
        )

    def _camera_model(self) -> CameraModel:
        pos, rot = self.world.camera_pose()
        fx, fy, cx, cy = self.world.camera_intrinsics(self.width, self.height)
        return CameraModel(
            fx=fx,
            fy=fy,
            cx=cx,
            cy=cy,
            width=self.width,
            height=self.height,
            position=[float(v) for v in pos],
            rotation=[float(v) for v in np.ravel(rot)],
        )

    def _encode_image(self, rgb: np.ndarray, encoding: str, stamp: float) -> Image:
        if encoding == "jpeg":
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]
            )
            if not ok:
                raise BusError(ErrorCode.INTERNAL, "JPEG encoding failed")
            return Image(
                width=rgb.shape[1],
                height=rgb.shape[0],
                encoding="jpeg",
                data=buf.tobytes(),
                stamp=stamp,
            )
        return Image.from_array(rgb, stamp=stamp)

    def _render_frame(self, renderer: FrameRenderer, encoding: str) -> Frame:
        with self.lock:
            g = renderer.snapshot(self.world)
            camera = self._camera_model()
            sim_time = float(self.world.data.time)
            q = [float(v) for v in self.world.arm_q()]
            seed = self._scene_seed
        rgb = renderer.render(g)
        stamp = time.time()
        self._seq += 1
        return Frame(
            seq=self._seq,
            stamp=stamp,
            sim_time=sim_time,
            image=self._encode_image(rgb, encoding, stamp),
            camera=camera,
            arm_q=q,
            scene_seed=seed,
        )

    def state(self) -> RobotState:
        """The robot's current state."""
        with self.lock:
            return RobotState(
                stamp=time.time(),
                sim_time=float(self.world.data.time),
                joints=list(ARM_JOINTS),
                q=[float(v) for v in self.world.arm_q()],
                qd=[float(v) for v in self.world.arm_qd()],
                gripper=self.world.gripper,
                gripper_opening=float(self.world.gripper_opening()),
                held=self.world.held_object(),
                busy=self.motion.locked(),
                instance=self.instance,
                fault=self._fault,
                scene_seed=self._scene_seed,
            )

    def _render_loop(self) -> None:
        try:
            renderer = FrameRenderer(self.world, self.width, self.height)
        except BaseException as err:  # reported to __init__
            self._render_error = err
            self._render_ready.set()
            return
        self._render_ready.set()
        # rate > 0: that many Hz; rate < 0: as fast as frames render; rate == 0: no stream
        period = 1.0 / self.rate if self.rate > 0 else (0.0 if self.rate < 0 else None)
        next_t = time.monotonic()
        try:
            while not self._closing.is_set():
                wait = 0.5 if period is None else max(0.0, next_t - time.monotonic())
                try:
                    fut, encoding = self._captures.get(timeout=wait)
                except queue.Empty:
                    if period is None:
                        continue
                    next_t = max(next_t + period, time.monotonic() - period)
                    frame = self._render_frame(renderer, self.stream_encoding)
                    self.frame_pub.put(encode(frame))
                    self.state_pub.put(encode(self.state()))
                    continue
                try:
                    fut.set_result(self._render_frame(renderer, encoding))
                except BaseException as err:
                    fut.set_exception(err)
        finally:
            renderer.close()

    def _take_motion(self, what: str) -> None:
        if not self.motion.acquire(blocking=False):
            raise BusError(ErrorCode.BUSY, f"cannot {what}: the arm is executing another command")

    # --- motion leases -----------------------------------------------------------------------

    def _on_departure(self, token: str) -> None:
        lease = self._lease
        if lease is not None:
            lease.owner_gone(token)

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        lease = self._lease
        if lease is None:
            return
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except BusError:
            return
        if beat.motion_id == lease.motion_id:
            lease.beat()

    def _start_lease(
        self, what: str, owners: list[str], motion_id: str, hb: float, duration: float
    ) -> Lease:
        """Refuse a motion whose owners are not on the bus; else make it the current lease."""
        missing = self.presence.wait_alive(owners, timeout=1.0)
        if missing:
            raise BusError(
                ErrorCode.FAILED,
                f"refusing to {what}: its owner {', '.join(missing)} is not alive on the bus",
            )
        lease = Lease(owners, motion_id, hb, duration)
        self._lease = lease
        self._fault = ""
        return lease

    def _abort(self, what: str, lease: Lease, reason: str, done: int, total: int) -> BusError:
        """Hold the arm where it is and say why the motion stopped."""
        with self.lock:
            q = self.world.arm_q()
            self.world.set_arm_target(q)
        elapsed = time.monotonic() - lease.started
        self._fault = f"{what} stopped after {elapsed:.2f} s: {reason}"
        log.warning("%s (%d/%d samples); holding at %s", self._fault, done, total, np.round(q, 4))
        self.state_pub.put(encode(self.state()))
        return BusError(
            ErrorCode.FAILED,
            f"{self._fault}; the arm holds at step {done} of {total}",
        )

    # --- handlers --------------------------------------------------------------------------

    def on_robot(self, _req: TruthRequest) -> RobotDescription:
        """The robot description (joints with limits, geometry, grippers, the live camera)."""
        with self.lock:
            return msgspec.structs.replace(self.world.description(), camera=self._camera_model())

    def on_reset(self, req: ResetRequest) -> SceneReply:
        """Build a new scene from a seed."""
        if req.gripper is not None and req.gripper not in GRIPPERS:
            raise BusError(
                ErrorCode.BAD_REQUEST,
                f"unknown gripper {req.gripper!r} (known: {', '.join(GRIPPERS)})",
            )
        for name in req.objects or []:
            if name not in OBJECT_CLASSES:
                raise BusError(
                    ErrorCode.BAD_REQUEST,
                    f"unknown object {name!r} (known: {', '.join(OBJECT_CLASSES)})",
                )
        self._take_motion("reset")
        try:
            with self.lock:
                try:
                    info = self.world.reset(
                        req.seed,
                        gripper=req.gripper,
                        objects=req.objects,
                        distractors=req.distractors,
                        poses=req.poses,
                    )
                except ValueError as err:
                    raise BusError(ErrorCode.BAD_REQUEST, str(err)) from None
                self._scene_seed = req.seed
                self._desc = self.world.description()
            log.info(
                "reset: seed %d, gripper %s, objects %s, distractors %s",
                info.seed,
                info.gripper,
                info.objects,
                info.distractors,
            )
            return SceneReply(
                seed=info.seed,
                gripper=info.gripper,
                objects=list(info.objects),
                distractors=list(info.distractors),
            )
        finally:
            self.motion.release()

    def on_capture(self, req: CaptureRequest) -> Frame:
        """Render a frame now, with the camera pose it was taken from."""
        fut: Future = Future()
        self._captures.put((fut, req.encoding))
        try:
            return fut.result(timeout=10.0)
        except TimeoutError:
            raise BusError(
                ErrorCode.TIMEOUT, "renderer did not produce a frame within 10 s"
            ) from None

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
        lower, upper, vmax = self._limits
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

    def _pace(self, t0_wall: float, t0_sim: float) -> None:
        if self.realtime:
            ahead = (self.world.data.time - t0_sim) - (time.monotonic() - t0_wall)
            if ahead > 0:
                time.sleep(ahead)

    def _behind(self, t0_wall: float, t0_sim: float) -> float:
        """How far a real-time motion lags its schedule (0 in fast pacing)."""
        if not self.realtime:
            return 0.0
        return (time.monotonic() - t0_wall) - (float(self.world.data.time) - t0_sim)

    def on_execute(self, req: ExecuteRequest) -> ExecuteReply:
        """Run a joint trajectory, sample by sample, and report how well it was tracked."""
        pts = self.validate_trajectory(req)
        self._take_motion("execute")
        try:
            lease = self._start_lease(
                "execute", req.owner, req.motion_id, req.heartbeat_timeout, len(pts) * req.dt
            )
            t0_wall, t0_sim = time.monotonic(), float(self.world.data.time)
            steps_per_point = max(1, round(req.dt / self.world.control_dt))
            err_max = np.zeros(len(ARM_JOINTS))
            for i, p in enumerate(pts):
                reason = lease.check(self._behind(t0_wall, t0_sim))
                if reason:
                    raise self._abort("execute", lease, reason, i, len(pts))
                with self.lock:
                    self.world.set_arm_target(p)
                    self.world.step(steps_per_point)
                    q_now = self.world.arm_q()
                    err_max = np.maximum(err_max, np.abs(q_now - p))
                self._trace.append((time.time(), q_now.tolist()))
                self._pace(t0_wall, t0_sim)
            with self.lock:  # let the arm settle on the last point
                self.world.step(max(1, round(0.1 / self.world.control_dt)))
                final = self.world.arm_q()
                held = self.world.held_object()
                sim_dur = float(self.world.data.time) - t0_sim
            self.state_pub.put(encode(self.state()))
            return ExecuteReply(
                samples=len(pts),
                sim_duration=sim_dur,
                wall_duration=time.monotonic() - t0_wall,
                final_q=[float(v) for v in final],
                max_tracking_error=[float(v) for v in err_max],
                held=held,
            )
        finally:
            self._lease = None
            self.motion.release()

    def on_gripper(self, req: GripperRequest) -> GripperReply:
        """Open or close the gripper and wait until the fingers settle."""
        self._take_motion(f"{req.command} the gripper")
        try:
            settled_for, last, max_time = 0, None, 1.5
            what = f"gripper {req.command}"
            lease = self._start_lease(
                what, req.owner, req.motion_id, req.heartbeat_timeout, max_time
            )
            t0_wall, t0_sim = time.monotonic(), float(self.world.data.time)
            with self.lock:
                self.world.set_gripper(req.command)
            steps = 0
            while float(self.world.data.time) - t0_sim < max_time:
                reason = lease.check(self._behind(t0_wall, t0_sim))
                if reason:
                    with self.lock:
                        self.world.hold_gripper()
                    raise self._abort(what, lease, reason, steps, int(max_time / 0.01))
                steps += 1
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
                self._pace(t0_wall, t0_sim)
            with self.lock:
                reply = GripperReply(
                    command=req.command,
                    opening=float(self.world.gripper_opening()),
                    held=self.world.held_object(),
                )
            self.state_pub.put(encode(self.state()))
            return reply
        finally:
            self._lease = None
            self.motion.release()

    def on_truth(self, _req: TruthRequest) -> TruthReply:
        """Ground-truth object poses (evaluation only)."""
        with self.lock:
            objs = [
                ObjectPose(
                    name=o.name,
                    kind=o.kind,
                    position=[float(v) for v in o.pos],
                    yaw=float(o.yaw),
                    size=[float(v) for v in o.size],
                )
                for o in self.world.object_states()
            ]
            return TruthReply(objects=objs, sim_time=float(self.world.data.time))

    def on_trace(self, req: TraceRequest) -> TraceReply:
        """The joint trace of the motions since ``req.since`` (evaluation only)."""
        rows = [(t, q) for t, q in list(self._trace) if t >= req.since]
        return TraceReply(
            instance=self.instance, stamps=[t for t, _ in rows], q=[q for _, q in rows]
        )

    def on_stop(self, _req: StopRequest) -> StopReply:
        """Stop the motion in progress; the arm holds where it is."""
        lease = self._lease
        if lease is not None:
            lease.fail("stopped by a stop request")
        with self.lock:
            self.world.set_arm_target(self.world.arm_q())
        return StopReply(stopped=True)

    def close(self) -> None:
        """Stop serving and streaming; a motion in progress stops and holds first."""
        lease = self._lease
        if lease is not None:
            lease.fail("the sim is shutting down")
        self.service.close()
        self._beats.undeclare()
        self.presence.close()
        self._closing.set()
        self._render_thread.join(timeout=5)
        self.frame_pub.undeclare()
        self.state_pub.undeclare()
