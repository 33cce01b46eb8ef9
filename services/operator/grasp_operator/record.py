"""``grasp record OUT.mcap``: what the robot saw and did, from the bus, in MCAP (foxglove-sdk).

Two kinds of channels, both with the bus time of every message:
- the exact bus payloads, one channel per key and message type (message encoding
  ``msgpack``, schema name ``grasp.v3.<Type>`` from the payload's Zenoh encoding): frames,
  robot state, detections, pick progress, heartbeats and every tapped query (trajectories,
  gripper commands, resets, stops, picks with their results, detect and angle replies; see
  grasp_bus.keys.TAPPED). ``grasp replay`` reads these, so replay is exact;
- Foxglove's own typed schemas (protobuf, written by the SDK), so the file opens in Foxglove
  with things to look at: ``/camera`` (foxglove.RawImage, the frame's pixels as sent) or
  ``/camera/compressed`` (foxglove.CompressedImage, for ``--stream-encoding jpeg``),
  ``/detections`` (foxglove.ImageAnnotations: boxes, labels, scores), ``/joints``
  (foxglove.JointStates: the arm's joints and the gripper opening), ``/tf``
  (foxglove.FrameTransforms: the tool in the world, by forward kinematics of the sim's
  description), ``/log`` (foxglove.Log: failed stages, failed picks, motion faults) and
  ``/liveliness`` (foxglove.Log: a service's token appearing, info, or going, warning).
The same ``Views`` feed ``grasp view`` (grasp_operator.view): only the sink differs, a file
here, Foxglove's WebSocket server there. Ctrl-C (or SIGTERM, or ``--seconds``) ends the
recording with a complete, indexed file.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import foxglove
import numpy as np
import zenoh
from foxglove import channels as fc
from foxglove import messages as fm

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import (
    ENCODING_PREFIX,
    DetectReply,
    ExecuteReply,
    Frame,
    GraspResult,
    PickProgress,
    RobotState,
    Tap,
    decode,
)

# "grasp.v3.": the schema name of a raw channel is this and the payload's message type
SCHEMA_PREFIX = ENCODING_PREFIX.split(";", 1)[1]
COLOURS = {"cylinder": (1.0, 0.3, 0.3), "parallelepiped": (0.3, 0.8, 0.3), "toroid": (0.3, 0.5, 1)}
CAMERA_FRAME = "gripper_cam"
_CLEAR = fm.Color(r=0.0, g=0.0, b=0.0, a=0.0)
_SHADE = fm.Color(r=0.0, g=0.0, b=0.0, a=0.5)


def _ts(t: float) -> fm.Timestamp:
    return fm.Timestamp(sec=int(t), nsec=int((t % 1) * 1e9))


def _type_of(sample: zenoh.Sample) -> str:
    enc = str(sample.encoding)
    return enc[len(ENCODING_PREFIX) :] if enc.startswith(ENCODING_PREFIX) else "bytes"


def _box(x1: float, y1: float, x2: float, y2: float, col: fm.Color, t: fm.Timestamp):
    corners = [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
    return fm.PointsAnnotation(
        timestamp=t,
        type=fm.PointsAnnotationType.LineLoop,
        points=[fm.Point2(x=float(x), y=float(y)) for x, y in corners],
        outline_color=col,
        fill_color=_CLEAR,
        thickness=2.0,
    )


class Views:
    """The channels of a recording (or of ``grasp view``), derived from bus samples.

    Every channel lives in one foxglove Context; the sink (an MCAP file, a WebSocket server)
    is opened on that context by the subclass. Channels are made on their first message, so
    a recording lists only what happened.
    """

    def __init__(self) -> None:
        self.context = foxglove.Context()
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self._fault = ""
        self._raw: dict[tuple[str, str], foxglove.Channel] = {}
        self._typed: dict[str, object] = {}
        self.kinematics = None  # a grasp_robotics Scara: /tf gets the tool's pose from it

    def use_description(self, session: zenoh.Session) -> None:
        """Ask the sim for the robot description, so /tf can show where the tool is."""
        from grasp_bus.messages import RobotDescription
        from grasp_robotics.kinematics import Scara
        from grasp_runtime.client import call_retry

        with contextlib.suppress(BusError):  # no sim now: the recording has no /tf
            desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription, timeout=3.0)
            self.kinematics = Scara.from_description(desc)

    # --- the two kinds of channel ------------------------------------------------------------

    def write_raw(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The exact bus payload on its key's channel (msgpack, schema ``grasp.v3.<typ>``)."""
        with self._lock:
            ch = self._raw.get((key, typ))
            if ch is None:
                schema = foxglove.Schema(name=SCHEMA_PREFIX + typ, encoding="", data=b"")
                ch = self._raw[(key, typ)] = foxglove.Channel(
                    key, schema=schema, message_encoding="msgpack", context=self.context
                )
            self.counts[key] = self.counts.get(key, 0) + 1
        ch.log(data, log_time=t_ns)

    def write(self, topic: str, make: Callable[..., object], msg: object, t_ns: int) -> None:
        """A Foxglove message on ``topic``, whose typed channel ``make`` builds the first time."""
        with self._lock:
            ch = self._typed.get(topic)
            if ch is None:
                ch = self._typed[topic] = make(topic, context=self.context)
            self.counts[topic] = self.counts.get(topic, 0) + 1
        ch.log(msg, log_time=t_ns)

    def run(self, session: zenoh.Session, seconds: float | None, banner: str) -> float:
        """Feed every bus sample and liveliness change to these views; returns seconds run.

        Until ``seconds`` pass or SIGINT/SIGTERM; the caller then closes its sink.
        """
        stop = threading.Event()
        old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        subs = [
            session.declare_subscriber(f"{keys.PREFIX}/**", self.on_sample),
            session.liveliness().declare_subscriber(
                f"{keys.PREFIX}/**", self.on_token, history=True
            ),
        ]
        print(banner, flush=True)
        try:
            stop.wait(seconds)
        finally:
            for s in subs:
                s.undeclare()
            for s, h in old.items():
                signal.signal(s, h)
        return time.monotonic() - t0

    # --- derived Foxglove messages -----------------------------------------------------------

    def frame(self, f: Frame, t_ns: int) -> None:
        """A frame's image as it came: RawImage on /camera, or JPEG on /camera/compressed."""
        im = f.image
        if im.encoding == "jpeg":
            msg = fm.CompressedImage(
                timestamp=_ts(f.stamp), frame_id=CAMERA_FRAME, data=im.data, format="jpeg"
            )
            self.write("/camera/compressed", fc.CompressedImageChannel, msg, t_ns)
            return
        raw = fm.RawImage(
            timestamp=_ts(f.stamp),
            frame_id=CAMERA_FRAME,
            width=im.width,
            height=im.height,
            encoding=im.encoding,  # rgb8 or mono8: Foxglove's names too
            step=im.width * (3 if im.encoding == "rgb8" else 1),
            data=im.data,
        )
        self.write("/camera", fc.RawImageChannel, raw, t_ns)

    def detections(self, d: DetectReply, t_ns: int) -> None:
        """Boxes, labels and scores as foxglove.ImageAnnotations on /detections."""
        t = _ts(d.stamp)
        points, texts = [], []
        for det in d.detections:
            r, g, b = COLOURS.get(det.label, (1.0, 1.0, 0.0))
            col = fm.Color(r=r, g=g, b=b, a=1.0)
            x1, y1, x2, y2 = det.box
            points.append(_box(x1, y1, x2, y2, col, t))
            texts.append(
                fm.TextAnnotation(
                    timestamp=t,
                    position=fm.Point2(x=float(x1), y=max(0.0, float(y1) - 2)),
                    text=f"{det.label} {det.score:.2f}",
                    font_size=10.0,
                    text_color=col,
                    background_color=_SHADE,
                )
            )
        msg = fm.ImageAnnotations(points=points, texts=texts)
        self.write("/detections", fc.ImageAnnotationsChannel, msg, t_ns)

    def joints(self, st: RobotState, t_ns: int) -> None:
        """The arm's joints and the gripper opening as foxglove.JointStates on /joints."""
        qd = st.qd if len(st.qd) == len(st.q) else [0.0] * len(st.q)
        js = [
            fm.JointState(name=n, position=float(q), velocity=float(v))
            for n, q, v in zip(st.joints, st.q, qd, strict=False)
        ]
        js.append(fm.JointState(name="gripper_opening", position=float(st.gripper_opening)))
        self.write(
            "/joints",
            fc.JointStatesChannel,
            fm.JointStates(timestamp=_ts(st.stamp), joints=js),
            t_ns,
        )

    def transforms(self, q: list[float], stamp: float, t_ns: int) -> None:
        """The tool's pose in the world as foxglove.FrameTransforms on /tf."""
        x, y, z, yaw = self.kinematics.fk(np.asarray(q, dtype=float))
        tf = fm.FrameTransform(
            timestamp=_ts(stamp),
            parent_frame_id="world",
            child_frame_id="tool",
            translation=fm.Vector3(x=float(x), y=float(y), z=float(z)),
            rotation=fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        )
        self.write("/tf", fc.FrameTransformsChannel, fm.FrameTransforms(transforms=[tf]), t_ns)

    def log(self, level: fm.LogLevel, message: str, name: str, t_ns: int, topic: str = "/log"):
        """An event as foxglove.Log on ``topic`` (/log: errors and warnings)."""
        msg = fm.Log(timestamp=_ts(t_ns / 1e9), level=level, message=message, name=name)
        self.write(topic, fc.LogChannel, msg, t_ns)

    def derived(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The Foxglove view of one bus message, where it has one."""
        if typ == "Frame":
            self.frame(decode(data, Frame), t_ns)
        elif typ == "RobotState":
            st = decode(data, RobotState)
            self.joints(st, t_ns)
            if self.kinematics is not None:
                self.transforms(st.q, st.stamp, t_ns)
            if st.fault and st.fault != self._fault:
                self.log(fm.LogLevel.Error, st.fault, "grasp-sim", t_ns)
            self._fault = st.fault
        elif typ == "DetectReply":
            self.detections(decode(data, DetectReply), t_ns)
        elif typ == "PickProgress":
            p = decode(data, PickProgress)
            if p.event == "end" and not p.ok:
                msg = f"stage {p.stage} failed: {p.detail}"
                self.log(fm.LogLevel.Warning, msg, "grasp-planner", t_ns)
        elif typ == "Tap":
            self._tap(decode(data, Tap), t_ns)

    def _tap(self, tap: Tap, t_ns: int) -> None:
        if tap.error is not None:
            msg = f"{tap.resource}: {tap.error.message} [{tap.error.code}]"
            self.log(fm.LogLevel.Error, msg, tap.service, t_ns)
        elif tap.reply and tap.reply_type == "DetectReply":
            self.detections(decode(tap.reply, DetectReply), t_ns)
        elif tap.reply and tap.reply_type == "ExecuteReply":
            rep = decode(tap.reply, ExecuteReply)
            if rep.frame is not None:
                self.frame(rep.frame, t_ns)
        elif tap.reply and tap.reply_type == "GraspResult":
            res = decode(tap.reply, GraspResult)
            if not res.success and res.error:
                msg = f"pick of the {res.object} failed: {res.error.message}"
                self.log(fm.LogLevel.Error, msg, "grasp-planner", t_ns)

    def on_sample(self, sample: zenoh.Sample) -> None:
        """A subscribed sample: its exact payload, then its Foxglove view."""
        t_ns = time.time_ns()
        key, typ, data = str(sample.key_expr), _type_of(sample), sample.payload.to_bytes()
        self.write_raw(key, typ, data, t_ns)
        with contextlib.suppress(BusError):  # an undecodable payload is still recorded exactly
            self.derived(key, typ, data, t_ns)

    def on_token(self, sample: zenoh.Sample) -> None:
        """A liveliness change on /liveliness: the token's key, appeared (info) or gone."""
        t_ns = time.time_ns()
        token = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            level, text = fm.LogLevel.Info, f"{token} appeared"
        else:
            level, text = fm.LogLevel.Warning, f"{token} went"
        self.log(level, text, token.split("/")[1] if "/" in token else token, t_ns, "/liveliness")


class Recorder(Views):
    """Views written into one MCAP file by the SDK's writer (thread-safe)."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path
        opts = foxglove.mcap.MCAPWriteOptions(chunk_size=256 * 1024, compression_threads=0)
        self._writer = foxglove.open_mcap(
            path, allow_overwrite=True, context=self.context, writer_options=opts
        )

    def close(self) -> None:
        """Finish the file: summary, index and footer (a complete MCAP)."""
        self._writer.close()


def record(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Record until ``--seconds`` pass, or until Ctrl-C / SIGTERM (``--until-stop``)."""
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = Recorder(out)
    rec.use_description(session)
    try:
        ran = rec.run(session, args.seconds, f"grasp record: recording into {out} (Ctrl-C to stop)")
    finally:
        rec.close()
    return {"out": str(out), "seconds": round(ran, 1), "messages": rec.counts}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``record`` subcommand."""
    r = sub.add_parser("record", help="record the bus (frames, state, motions, picks) as MCAP")
    r.add_argument("out", help="the .mcap file to write")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--seconds", type=float, default=None, help="stop after S seconds")
    g.add_argument("--until-stop", action="store_true", help="until Ctrl-C (the default)")
