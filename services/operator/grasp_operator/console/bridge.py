"""The console's one client of the bus: what the page shows, and the actions its buttons take.

Subscriptions: frames (the latest kept, annotated with the latest detections and JPEG-encoded
once for every browser), robot state, pick progress. Threads: an encoder (one JPEG per new
frame), a perception loop (detect, and the angle of the parallelepiped, at ``detect_hz`` on
the latest frame: the same drawing as ``grasp snapshot``), a health loop (grasp status's
table every second). Actions run in worker threads and report back as events; every error
the bus returns becomes an event with its code and message.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    Frame,
    GraspRequest,
    GraspResult,
    PickProgress,
    ResetRequest,
    RobotState,
    SceneReply,
    StopReply,
    StopRequest,
    decode,
)
from grasp_operator.audit import who
from grasp_operator.look import look
from grasp_operator.results import result_dict
from grasp_operator.status import service_states
from grasp_robotics.images import image_to_array
from grasp_runtime.client import call, call_retry
from grasp_runtime.presence import declare_client_token

log = logging.getLogger("grasp-console")

Event = dict
PICK_TIMEOUT = 120.0


def error_event(action: str, err: BusError) -> Event:
    """A bus error as the page shows it: the action, the code and the message in words."""
    return {"type": "error", "action": action, "code": str(err.code), "message": err.message}


class Bridge:
    """Bus state for the page; ``emit`` gets every event, ``on_frame`` every new JPEG."""

    def __init__(
        self,
        session: zenoh.Session,
        emit: Callable[[Event], None],
        on_frame: Callable[[], None],
        detect_hz: float = 5.0,
        timeout: float = 5.0,
    ) -> None:
        self.session, self.emit, self.on_frame = session, emit, on_frame
        self.detect_hz, self.timeout = detect_hz, timeout
        self.token, self.owner = declare_client_token(session, "operator")
        self.jpeg: bytes = b""
        self.jpeg_seq = 0
        self.overlay: tuple[list, float | None] = ([], None)
        self.last_health: Event = {}
        self.busy = ""  # the action this console runs now (pick, acquire, retrain)
        self._frame: Frame | None = None
        self._new_frame = threading.Event()
        self._stop = threading.Event()
        self._state_at = 0.0
        self._lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(keys.SIM_FRAME, self._on_frame_sample),
            session.declare_subscriber(keys.SIM_STATE, self._on_state),
            session.declare_subscriber(keys.PLANNER_PROGRESS, self._on_progress),
        ]
        self._threads = [
            threading.Thread(target=self._encode_loop, name="console-encode", daemon=True),
            threading.Thread(target=self._perceive_loop, name="console-detect", daemon=True),
            threading.Thread(target=self._health_loop, name="console-health", daemon=True),
        ]
        for t in self._threads:
            t.start()

    # --- streams -------------------------------------------------------------------------------

    def _on_frame_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._frame = decode(sample.payload.to_bytes(), Frame)
        except BusError as err:
            log.warning("bad frame on the bus: %s", err.message)
            return
        self._new_frame.set()

    def _encode_loop(self) -> None:
        from grasp_operator.draw import annotate

        while not self._stop.is_set():
            if not self._new_frame.wait(0.5):
                continue
            self._new_frame.clear()
            frame = self._frame
            if frame is None:
                continue
            dets, angle = self.overlay
            img = annotate(image_to_array(frame.image), dets, angle, scale=2)
            ok, buf = cv2.imencode(
                ".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85]
            )
            if ok:
                self.jpeg, self.jpeg_seq = buf.tobytes(), frame.seq
                self.on_frame()

    def _perceive_loop(self) -> None:
        period = 1.0 / self.detect_hz if self.detect_hz > 0 else None
        while period and not self._stop.wait(period):
            frame = self._frame
            if frame is None:
                continue
            try:
                dets, angle, notes = look(self.session, frame, timeout=self.timeout)
            except BusError as err:
                self.overlay = ([], None)
                self.emit({"type": "perception", "ok": False, "message": err.message})
                continue
            self.overlay = (dets, angle)
            self.emit(
                {
                    "type": "perception",
                    "ok": True,
                    "detections": [{"label": d.label, "score": round(d.score, 3)} for d in dets],
                    "angle_deg": None if angle is None else round(angle, 1),
                    "models": notes,
                }
            )

    def _on_state(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        if now - self._state_at < 0.2:  # 5 Hz is plenty for people
            return
        self._state_at = now
        try:
            st = decode(sample.payload.to_bytes(), RobotState)
        except BusError:
            return
        self.emit(
            {
                "type": "state",
                "joints": dict(zip(st.joints, [round(v, 4) for v in st.q], strict=False)),
                "gripper": st.gripper,
                "gripper_command": st.gripper_command,
                "opening_mm": round(st.gripper_opening * 1000, 1),
                "held": st.held,
                "busy": st.busy,
                "fault": st.fault,
                "scene_seed": st.scene_seed,
            }
        )

    def _on_progress(self, sample: zenoh.Sample) -> None:
        try:
            p = decode(sample.payload.to_bytes(), PickProgress)
        except BusError:
            return
        self.emit(
            {
                "type": "progress",
                "object": p.object,
                "stage": p.stage,
                "event": p.event,
                "ok": p.ok,
                "duration_s": round(p.duration_s, 3),
                "detail": p.detail,
            }
        )

    def _health_loop(self) -> None:
        while not self._stop.wait(1.0):
            try:
                table = service_states(self.session, wait=0.8)
            except (BusError, zenoh.ZError) as err:
                table = {"error": str(err)}
            states = {k: v["state"] for k, v in table.items() if isinstance(v, dict)}
            self.last_health = {"type": "health", "services": states}
            self.emit(self.last_health)

    # --- actions ---------------------------------------------------------------------------

    def _claim(self, action: str) -> None:
        with self._lock:
            if self.busy:
                raise BusError(
                    ErrorCode.BUSY, f"this console is already running {self.busy}; wait for it"
                )
            self.busy = action
        self.emit({"type": "busy", "action": action, "busy": True})

    def _release(self, action: str) -> None:
        with self._lock:
            self.busy = ""
        self.emit({"type": "busy", "action": action, "busy": False})

    def run_in_background(self, action: str, fn: Callable[[], Event]) -> None:
        """Run ``fn`` in a thread; its result (or its bus error) becomes an event."""
        self._claim(action)

        def job() -> None:
            try:
                self.emit(fn())
            except BusError as err:
                self.emit(error_event(action, err))
            except Exception as err:  # a bug must still reach the page, in words
                log.exception("%s failed", action)
                self.emit(
                    {"type": "error", "action": action, "code": "internal", "message": str(err)}
                )
            finally:
                self._release(action)

        threading.Thread(target=job, name=f"console-{action}", daemon=True).start()

    def reset(self, seed: int, gripper: str | None) -> Event:
        """A new scene (quick: answered in the request)."""
        req = ResetRequest(seed=seed, gripper=gripper, caller=who("console reset"))
        req.validate()
        rep = call_retry(self.session, keys.SIM_RESET, req, SceneReply, timeout=self.timeout)
        return {"type": "scene", "seed": rep.seed, "gripper": rep.gripper, "objects": rep.objects}

    def pick(self, obj: str) -> Event:
        """One pick through the planner, on behalf of this console's token."""
        req = GraspRequest(object=obj, owner=self.owner)
        req.validate()
        res = call(self.session, keys.PLANNER_GRASP, req, GraspResult, timeout=PICK_TIMEOUT)
        return {"type": "result", **result_dict(res)}

    def stop(self) -> Event:
        """The emergency stop: never refused by this console, whatever runs."""
        rep = call_retry(
            self.session,
            keys.SIM_STOP,
            StopRequest(caller=who("console stop")),
            StopReply,
            timeout=2.0,
        )
        return {"type": "stopped", "stopped": rep.stopped}

    def acquire(self, n: int, seed: int, out: str) -> Event:
        """The paper's Acquisition: ``n`` detector crops with true angles, with progress."""
        from grasp_operator.acquire import AcquireOptions, acquire

        opts = _options(AcquireOptions, n=n, test=max(1, n // 5), seed=seed, out=out,
                        timeout=self.timeout)  # fmt: skip

        def progress(done: int, total: int) -> None:
            self.emit({"type": "job", "action": "acquire", "done": done, "total": total})

        return {"type": "acquired", **acquire(self.session, opts, on_progress=progress)}

    def retrain(self, data: str, epochs: int, accept_mae: float | None, out: str) -> Event:
        """Fine-tune the served angle network on acquired crops; hot-reload it if no worse."""
        from grasp_operator.acquire import RetrainOptions, retrain

        if not (Path(data) / "labels.json").is_file():
            raise BusError(
                ErrorCode.BAD_REQUEST, f"no acquired dataset at {data} (run Acquisition)"
            )
        opts = _options(RetrainOptions, data=[data], epochs=epochs, accept_mae=accept_mae,
                        out=out, timeout=self.timeout)  # fmt: skip

        def progress(done: int, total: int) -> None:
            self.emit({"type": "job", "action": "retrain", "done": done, "total": total})

        res = retrain(self.session, opts, on_progress=progress)
        return {
            "type": "retrained",
            "accepted": True,
            "mae_deg": res["val_mae_deg"],
            "served_mae_deg": res["served_val_mae_deg"],
            "model": res["model"],
            "sha256": res["sha256"],
        }

    def close(self) -> None:
        """Stop the loops and leave the bus."""
        self._stop.set()
        for s in self._subs:
            s.undeclare()
        for t in self._threads:
            t.join(timeout=2.0)
        self.token.undeclare()


def _options(cls: type, **values: object) -> object:
    """Typed options from the page's values; a bad value is a bad_request in words."""
    try:
        return cls(**values)
    except ValueError as err:
        raise BusError(ErrorCode.BAD_REQUEST, str(err)) from None
