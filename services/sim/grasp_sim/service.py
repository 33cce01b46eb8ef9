"""grasp-sim on the bus: streams frames and state, answers the robot and scene queries.

Queries: robot, reset, capture, state, execute, gripper, truth, trace, stop, audit (and
health, as every service). ``trace`` returns the arm's joints at every control step of the
last 60 s of motion, with wall-clock stamps: how fault tests read what the arm did after a
failure.
``audit`` returns the last execute, gripper, stop and reset requests with who sent them
(grasp_runtime.audit; each is also put on grasp/sim/v3/audit as it ends).

Motions (execute, gripper, stop, trace and their leases) are grasp_sim.control's; this module
wires them, the renderer, the scene and the queries together.

Threads: Zenoh callbacks hand queries to grasp_runtime.server's pool; one render thread owns the GL
contexts (stream frames and capture requests); physics runs inside execute/gripper requests,
one motion at a time (a second one gets a ``busy`` error). The world lock is held only while
physics steps or a frame is snapshotted, so frames keep streaming during motions.
"""

from __future__ import annotations

import hashlib
import logging
import queue
import threading
import time
import uuid
from concurrent.futures import Future

import cv2
import msgspec
import numpy as np
import zenoh

from grasp_bus import keys, limits
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    AuditRequest,
    CameraModel,
    CaptureRequest,
    ExecuteRequest,
    Frame,
    GripperRequest,
    Image,
    ObjectPose,
    ResetRequest,
    RobotDescription,
    RobotState,
    SceneReply,
    StateRequest,
    StopRequest,
    TraceRequest,
    TruthReply,
    TruthRequest,
    encode,
)
from grasp_runtime import publish
from grasp_runtime.audit import AuditLog
from grasp_runtime.server import Handler, Service
from grasp_sim import audit
from grasp_sim.control import CAPTURE_S, Motions
from grasp_sim.render import FrameRenderer
from grasp_sim.world import ARM_JOINTS, GRIPPERS, IMAGE_SIZE, OBJECT_CLASSES, World

log = logging.getLogger("grasp-sim")


class SimService:
    """The simulator service around one World."""

    def __init__(
        self,
        session: zenoh.Session,
        world: World,
        rate: float = 15.0,
        realtime: bool = True,
        width: int = IMAGE_SIZE[0],
        height: int = IMAGE_SIZE[1],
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
        self._closing = threading.Event()
        self._captures: queue.Queue[tuple[Future, str]] = queue.Queue()
        self._seq = 0
        self._scene_seed = scene_seed
        self.instance = uuid.uuid4().hex[:12]
        self.state_pub = session.declare_publisher(
            keys.SIM_STATE, congestion_control=zenoh.CongestionControl.DROP
        )
        self.motions = Motions(
            session, world, self.lock, realtime, self.capture, self.publish_state, self.instance
        )
        self._describe()
        self.frame_pub = session.declare_publisher(
            keys.SIM_FRAME, congestion_control=zenoh.CongestionControl.DROP, express=True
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
        self.audit = AuditLog(session, "sim", self.instance)
        audited = self.audit.audited  # who moved the arm (grasp_sim.audit words each entry)
        m = self.motions
        self.service = Service(
            session,
            "sim",
            {
                "robot": Handler(TruthRequest, self.on_robot),
                "reset": Handler(ResetRequest, audited("reset", self.on_reset, audit.reset)),
                "capture": Handler(CaptureRequest, self.on_capture),
                "execute": Handler(
                    ExecuteRequest,
                    audited("execute", m.on_execute, audit.execute),
                    max_payload=payload,
                ),
                "gripper": Handler(GripperRequest, audited("gripper", m.on_gripper, audit.gripper)),
                "truth": Handler(TruthRequest, self.on_truth),
                "trace": Handler(TraceRequest, m.on_trace),
                "state": Handler(StateRequest, lambda _req: self.state()),
                "stop": Handler(StopRequest, audited("stop", m.on_stop, audit.stop)),
                "audit": Handler(AuditRequest, self.audit.on_query),
            },
            instance=self.instance,
        )

    # --- helpers ---------------------------------------------------------------------------

    def _describe(self) -> None:
        """Take the world's (new) description: joint limits and the content hash callers cache by."""
        self._desc = self.world.description()
        self._desc_hash = hashlib.sha1(encode(self._desc)).hexdigest()[:16]
        self.motions.describe(self._desc)

    def publish_state(self) -> None:
        """Publish the state now (after a motion ends or stops)."""
        publish.put(self.state_pub, self.state())

    def capture(self, encoding: str) -> Frame:
        """Render a frame now on the render thread, with the camera pose it was taken from."""
        fut: Future = Future()
        self._captures.put((fut, encoding))
        try:
            return fut.result(timeout=CAPTURE_S)
        except TimeoutError:
            raise BusError(
                ErrorCode.TIMEOUT, f"renderer did not produce a frame within {CAPTURE_S:.0f} s"
            ) from None

    def _camera_model(self) -> CameraModel:
        return self.world.camera_model(self.width, self.height)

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
                busy=self.motions.motion.locked(),
                instance=self.instance,
                fault=self.motions.fault,
                scene_seed=self._scene_seed,
                gripper_command=self.world.gripper_command,
                description_hash=self._desc_hash,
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
                    publish.put(self.frame_pub, frame)
                    publish.put(self.state_pub, self.state())
                    continue
                try:
                    fut.set_result(self._render_frame(renderer, encoding))
                except BaseException as err:
                    fut.set_exception(err)
        finally:
            renderer.close()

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
        self.motions.take("reset")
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
                self._describe()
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
            self.motions.motion.release()

    def on_capture(self, req: CaptureRequest) -> Frame:
        """Render a frame now, with the camera pose it was taken from."""
        return self.capture(req.encoding)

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

    def close(self) -> None:
        """Stop serving and streaming; a motion in progress stops and holds first."""
        self.motions.close("the sim is shutting down")
        self.service.close()
        self._closing.set()
        self._render_thread.join(timeout=5)
        self.frame_pub.undeclare()
        self.state_pub.undeclare()
        self.audit.close()
