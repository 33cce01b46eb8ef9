"""``grasp replay IN.mcap``: recorded frames back on the bus, or a detector compared on them.

Plain replay publishes the recorded payloads of the chosen keys (default: the frame stream)
byte for byte, with their encodings, at the recorded pacing (``--rate``) or as fast as
possible (``--fast``), so a detector in stream mode runs on them as if live.
``--compare`` runs the detector on the bus now on every recorded frame that has recorded
detections (streamed frames, and the frames of captures and looks, by their ``seq``) and
reports, per class, how many recorded detections it matched (same label, IoU >= 0.5),
missed, and added, with the mean IoU of the matches: how a new detector is tried before it
is swapped in.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    ENCODING_PREFIX,
    OBJECT_NAMES,
    DetectReply,
    DetectRequest,
    ExecuteReply,
    Frame,
    Tap,
    decode,
)
from grasp_operator.record import SCHEMA_PREFIX
from grasp_runtime.client import call_retry

IOU_MATCH = 0.5


def raw_messages(
    path: Path, topics: set[str] | None = None
) -> Iterator[tuple[str, str, int, bytes]]:
    """(key, type, log_time ns, exact payload) of the recorded bus payloads, in time order."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding != "msgpack" or schema is None:
                continue
            if topics and channel.topic not in topics:
                continue
            yield channel.topic, schema.name.removeprefix(SCHEMA_PREFIX), msg.log_time, msg.data


def play(session: zenoh.Session, path: Path, topics: set[str], rate: float | None) -> dict:
    """Publish the recorded payloads of ``topics``; ``rate`` None = as fast as possible."""
    pubs: dict[str, zenoh.Publisher] = {}
    n, t_rec0, t0 = 0, None, time.monotonic()
    for key, typ, t_ns, data in raw_messages(path, topics):
        if t_rec0 is None:
            t_rec0 = t_ns
        if rate:
            ahead = (t_ns - t_rec0) / 1e9 / rate - (time.monotonic() - t0)
            if ahead > 0:
                time.sleep(ahead)
        pub = pubs.get(key)
        if pub is None:  # BLOCK: a replay as fast as possible must not drop what it replays
            pub = pubs[key] = session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        pub.put(data, encoding=zenoh.Encoding(ENCODING_PREFIX + typ))
        n += 1
    for p in pubs.values():
        p.undeclare()
    if n == 0:
        raise BusError(
            ErrorCode.BAD_REQUEST, f"{path} has no recorded messages on {sorted(topics)}"
        )
    return {"published": n, "topics": sorted(topics), "seconds": round(time.monotonic() - t0, 2)}


def _box_iou(a: list[float], b: list[float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def match(recorded: list, current: list) -> dict[str, dict]:
    """Per class: recorded detections matched by a current one, missing, extra, IoUs."""
    out = {c: {"matched": 0, "missing": 0, "extra": 0, "ious": []} for c in OBJECT_NAMES}
    for c in OBJECT_NAMES:
        rec = [d for d in recorded if d.label == c]
        cur = [d for d in current if d.label == c]
        used: set[int] = set()
        for r in rec:
            best, bi = 0.0, -1
            for i, d in enumerate(cur):
                iou = _box_iou(r.box, d.box)
                if i not in used and iou > best:
                    best, bi = iou, i
            if best >= IOU_MATCH:
                used.add(bi)
                out[c]["matched"] += 1
                out[c]["ious"].append(best)
            else:
                out[c]["missing"] += 1
        out[c]["extra"] += len(cur) - len(used)
    return out


def _recorded(path: Path) -> tuple[dict[int, Frame], list[DetectReply]]:
    """The recorded frames by seq (streamed and captured) and the recorded detections."""
    frames: dict[int, Frame] = {}
    dets: list[DetectReply] = []
    for _key, typ, _t, data in raw_messages(path):
        if typ == "Frame":
            f = decode(data, Frame)
            frames[f.seq] = f
        elif typ == "DetectReply":
            dets.append(decode(data, DetectReply))
        elif typ == "Tap":
            tap = decode(data, Tap)
            if not tap.reply:
                continue
            if tap.reply_type == "DetectReply":
                dets.append(decode(tap.reply, DetectReply))
            elif tap.reply_type == "Frame":
                f = decode(tap.reply, Frame)
                frames[f.seq] = f
            elif tap.reply_type == "ExecuteReply":
                rep = decode(tap.reply, ExecuteReply)
                if rep.frame is not None:
                    frames[rep.frame.seq] = rep.frame
    return frames, dets


def compare(session: zenoh.Session, path: Path, timeout: float) -> dict:
    """The detector on the bus now, on every recorded frame with recorded detections."""
    frames, dets = _recorded(path)
    pairs = [(frames[d.seq], d) for d in dets if d.seq in frames]
    if not pairs:
        raise BusError(
            ErrorCode.BAD_REQUEST,
            f"{path} has no frame with recorded detections to compare on "
            f"({len(frames)} frames, {len(dets)} detection replies)",
        )
    total = {c: {"matched": 0, "missing": 0, "extra": 0, "ious": []} for c in OBJECT_NAMES}
    model = ""
    for frame, rec in pairs:
        now = call_retry(
            session,
            keys.DETECTOR_DETECT,
            DetectRequest.for_frame(frame),
            DetectReply,
            timeout=timeout,
        )
        model = now.model
        for c, m in match(rec.detections, now.detections).items():
            for k in ("matched", "missing", "extra"):
                total[c][k] += m[k]
            total[c]["ious"] += m["ious"]
    by_class = {
        c: {
            "matched": v["matched"],
            "missing": v["missing"],
            "extra": v["extra"],
            "mean_iou": round(float(np.mean(v["ious"])), 4) if v["ious"] else None,
        }
        for c, v in total.items()
    }
    differs = any(v["missing"] or v["extra"] for v in by_class.values()) or any(
        v["mean_iou"] is not None and v["mean_iou"] < 0.99 for v in by_class.values()
    )
    return {
        "frames_compared": len(pairs),
        "recorded_model": pairs[0][1].model,
        "current_model": model,
        "by_class": by_class,
        "differs": differs,
    }


def replay(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """``grasp replay``: play the recording back, or compare the detector on it."""
    path = Path(args.inp)
    if not path.is_file():
        raise BusError(ErrorCode.BAD_REQUEST, f"no recording at {path}")
    if args.compare:
        return compare(session, path, args.timeout)
    topics = set(args.topic or [keys.SIM_FRAME])
    return play(session, path, topics, None if args.fast else args.rate)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``replay`` subcommand."""
    r = sub.add_parser("replay", help="publish a recording's frames again, or --compare a detector")
    r.add_argument("inp", metavar="IN.mcap")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="pacing, 1.0 = as recorded")
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    g.add_argument("--compare", action="store_true", help="the current detector vs the recording")
    r.add_argument("--topic", action="append", help=f"keys to publish (default {keys.SIM_FRAME})")
