"""``grasp record OUT.mcap``: what the robot saw and did, from the bus, in MCAP.

Two kinds of channels, both with the bus time of every message:
- the exact bus payloads, one channel per key and message type (message encoding
  ``msgpack``, schema name ``grasp.v3.<Type>`` from the payload's Zenoh encoding): frames,
  robot state, detections, pick progress, heartbeats and every tapped query (trajectories,
  gripper commands, resets, stops, picks with their results, detect and angle replies; see
  grasp_bus.keys.TAPPED), plus liveliness changes. ``grasp replay`` reads these, so replay
  is exact;
- Foxglove's schemas in JSON, so the file opens in Foxglove with things to look at:
  ``/camera`` (foxglove.RawImage), ``/detections`` (foxglove.ImageAnnotations: boxes, labels,
  scores), ``/joints`` (zgrasp.JointState), ``/tf`` (foxglove.FrameTransforms: the tool in
  the world, by forward kinematics of the sim's description), ``/log`` (foxglove.Log: failed
  stages, failed picks, motion faults).
Ctrl-C (or SIGTERM, or ``--seconds``) ends the recording with a complete, indexed file.
"""

from __future__ import annotations

import abc
import argparse
import base64
import contextlib
import json
import math
import signal
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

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
from grasp_robotics.images import image_to_array

RAW_IMAGE_SCHEMA = {
    "type": "object",
    "title": "foxglove.RawImage",
    "properties": {
        "timestamp": {"type": "object"},
        "frame_id": {"type": "string"},
        "width": {"type": "integer"},
        "height": {"type": "integer"},
        "encoding": {"type": "string"},
        "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}
COLOURS = {"cylinder": (1.0, 0.3, 0.3), "parallelepiped": (0.3, 0.8, 0.3), "toroid": (0.3, 0.5, 1)}


def _ts(t: float) -> dict:
    return {"sec": int(t), "nsec": int((t % 1) * 1e9)}


def _type_of(sample: zenoh.Sample) -> str:
    enc = str(sample.encoding)
    return enc[len(ENCODING_PREFIX) :] if enc.startswith(ENCODING_PREFIX) else "bytes"


class Views(abc.ABC):
    """The channels of a recording (or of ``grasp view``), derived from bus samples.

    Subclasses say where a message goes: ``write_raw`` (the exact payload) and
    ``write_json`` (a Foxglove-schema message).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self._fault = ""
        self.kinematics = None  # a grasp_robotics Scara: /tf gets the tool's pose from it

    def use_description(self, session: zenoh.Session) -> None:
        """Ask the sim for the robot description, so /tf can show where the tool is."""
        from grasp_bus.messages import RobotDescription
        from grasp_robotics.kinematics import Scara
        from grasp_runtime.client import call_retry

        with contextlib.suppress(BusError):  # no sim now: the recording has no /tf
            desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription, timeout=3.0)
            self.kinematics = Scara.from_description(desc)

    def transforms(self, q: list[float], stamp: float, t_ns: int) -> None:
        """The tool's pose in the world as foxglove.FrameTransforms on /tf."""
        x, y, z, yaw = self.kinematics.fk(np.asarray(q, dtype=float))
        tf = {
            "timestamp": _ts(stamp),
            "parent_frame_id": "world",
            "child_frame_id": "tool",
            "translation": {"x": x, "y": y, "z": z},
            "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
        }
        self.write_json("/tf", "foxglove.FrameTransforms", {"transforms": [tf]}, t_ns)

    @abc.abstractmethod
    def write_raw(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The exact bus payload on its key's channel."""

    @abc.abstractmethod
    def write_json(self, topic: str, schema: str, msg: dict, t_ns: int) -> None:
        """A Foxglove-schema message, JSON-encoded."""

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

    @staticmethod
    def json_schema(schema: str) -> bytes:
        """The JSON schema of a Foxglove channel (RawImage's says its data is base64)."""
        return json.dumps(
            RAW_IMAGE_SCHEMA if schema == "foxglove.RawImage" else {"type": "object"}
        ).encode()

    # --- derived Foxglove messages ---------------------------------------------------------

    # --- derived Foxglove messages ---------------------------------------------------------

    def frame(self, f: Frame, t_ns: int) -> None:
        """A frame as foxglove.RawImage on /camera."""
        rgb = image_to_array(f.image)
        self.write_json(
            "/camera",
            "foxglove.RawImage",
            {
                "timestamp": _ts(f.stamp),
                "frame_id": "gripper_cam",
                "width": int(rgb.shape[1]),
                "height": int(rgb.shape[0]),
                "encoding": "rgb8",
                "step": int(rgb.shape[1] * 3),
                "data": base64.b64encode(rgb.tobytes()).decode(),
            },
            t_ns,
        )

    def detections(self, d: DetectReply, t_ns: int) -> None:
        """Boxes, labels and scores as foxglove.ImageAnnotations on /detections."""
        points, texts = [], []
        for det in d.detections:
            r, g, b = COLOURS.get(det.label, (1.0, 1.0, 0.0))
            x1, y1, x2, y2 = det.box
            col = {"r": r, "g": g, "b": b, "a": 1.0}
            points.append(
                {
                    "timestamp": _ts(d.stamp),
                    "type": 2,  # LINE_LOOP
                    "points": [
                        {"x": x1, "y": y1},
                        {"x": x2, "y": y1},
                        {"x": x2, "y": y2},
                        {"x": x1, "y": y2},
                    ],
                    "outline_color": col,
                    "outline_colors": [],
                    "fill_color": {"r": 0, "g": 0, "b": 0, "a": 0},
                    "thickness": 2,
                }
            )
            texts.append(
                {
                    "timestamp": _ts(d.stamp),
                    "position": {"x": x1, "y": max(0.0, y1 - 2)},
                    "text": f"{det.label} {det.score:.2f}",
                    "font_size": 10,
                    "text_color": col,
                    "background_color": {"r": 0, "g": 0, "b": 0, "a": 0.5},
                }
            )
        msg = {"circles": [], "points": points, "texts": texts}
        self.write_json("/detections", "foxglove.ImageAnnotations", msg, t_ns)

    def log(self, level: int, message: str, name: str, t_ns: int) -> None:
        """An error or warning as foxglove.Log on /log (3 warning, 4 error)."""
        msg = {
            "timestamp": _ts(t_ns / 1e9),
            "level": level,
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
        }
        self.write_json("/log", "foxglove.Log", msg, t_ns)

    def derived(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The Foxglove view of one bus message, where it has one."""
        if typ == "Frame":
            self.frame(decode(data, Frame), t_ns)
        elif typ == "RobotState":
            st = decode(data, RobotState)
            msg = {
                "timestamp": _ts(st.stamp),
                "name": st.joints,
                "position": st.q,
                "velocity": st.qd,
                "gripper_opening": st.gripper_opening,
                "held": st.held,
            }
            self.write_json("/joints", "zgrasp.JointState", msg, t_ns)
            if self.kinematics is not None:
                self.transforms(st.q, st.stamp, t_ns)
            if st.fault and st.fault != self._fault:
                self.log(4, st.fault, "grasp-sim", t_ns)
            self._fault = st.fault
        elif typ == "DetectReply":
            self.detections(decode(data, DetectReply), t_ns)
        elif typ == "PickProgress":
            p = decode(data, PickProgress)
            if p.event == "end" and not p.ok:
                self.log(3, f"stage {p.stage} failed: {p.detail}", "grasp-planner", t_ns)
        elif typ == "Tap":
            self._tap(decode(data, Tap), t_ns)

    def _tap(self, tap: Tap, t_ns: int) -> None:
        if tap.error is not None:
            self.log(
                4, f"{tap.resource}: {tap.error.message} [{tap.error.code}]", tap.service, t_ns
            )
        elif tap.reply and tap.reply_type == "DetectReply":
            self.detections(decode(tap.reply, DetectReply), t_ns)
        elif tap.reply and tap.reply_type == "ExecuteReply":
            rep = decode(tap.reply, ExecuteReply)
            if rep.frame is not None:
                self.frame(rep.frame, t_ns)
        elif tap.reply and tap.reply_type == "GraspResult":
            res = decode(tap.reply, GraspResult)
            if not res.success and res.error:
                self.log(
                    4,
                    f"pick of the {res.object} failed: {res.error.message}",
                    "grasp-planner",
                    t_ns,
                )

    def on_sample(self, sample: zenoh.Sample) -> None:
        """A subscribed sample: its exact payload, then its Foxglove view."""
        t_ns = time.time_ns()
        key, typ, data = str(sample.key_expr), _type_of(sample), sample.payload.to_bytes()
        self.write_raw(key, typ, data, t_ns)
        with contextlib.suppress(BusError):  # an undecodable payload is still recorded exactly
            self.derived(key, typ, data, t_ns)

    def on_token(self, sample: zenoh.Sample) -> None:
        """A liveliness change: the token's key, and whether it appeared or went."""
        t_ns = time.time_ns()
        kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
        self.write_json(
            "/liveliness", "zgrasp.Liveliness", {"token": str(sample.key_expr), "event": kind}, t_ns
        )


class Recorder(Views):
    """Writes every sample it is given into one MCAP file (thread-safe)."""

    def __init__(self, path: Path) -> None:
        from mcap.writer import Writer

        super().__init__()
        self.path = path
        self._f = path.open("wb")
        self._w = Writer(self._f, chunk_size=256 * 1024)
        self._w.start(profile="", library="zgrasp grasp record")
        self._raw: dict[tuple[str, str], int] = {}
        self._fox: dict[str, int] = {}

    def _channel(self, topic: str, schema: str, encoding: str, data: bytes, msg_enc: str) -> int:
        sid = self._w.register_schema(name=schema, encoding=encoding, data=data)
        return self._w.register_channel(topic=topic, message_encoding=msg_enc, schema_id=sid)

    def write_raw(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The exact bus payload on its key's channel."""
        with self._lock:
            cid = self._raw.get((key, typ))
            if cid is None:
                cid = self._raw[(key, typ)] = self._channel(
                    key, f"grasp.v3.{typ}", "", b"", "msgpack"
                )
            self._w.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns)
            self.counts[key] = self.counts.get(key, 0) + 1

    def write_json(self, topic: str, schema: str, msg: dict, t_ns: int) -> None:
        """A Foxglove-schema message, JSON-encoded."""
        with self._lock:
            cid = self._fox.get(topic)
            if cid is None:
                cid = self._fox[topic] = self._channel(
                    topic, schema, "jsonschema", self.json_schema(schema), "json"
                )
            self._w.add_message(
                cid, log_time=t_ns, data=json.dumps(msg).encode(), publish_time=t_ns
            )
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        """Finish the file: summary, index and footer (a complete MCAP)."""
        with self._lock:
            self._w.finish()
            self._f.close()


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
