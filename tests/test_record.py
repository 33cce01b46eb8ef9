"""grasp record / replay / view: the views' typed Foxglove messages read back field by field,
then with real processes a recorded pick, read back, replayed, compared, and served live."""

import json
import os
import signal
import struct
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.messages import (
    CameraModel,
    Detection,
    DetectReply,
    Frame,
    GraspResult,
    Image,
    RobotState,
    Tap,
    decode,
    encode,
)
from grasp_operator.record import SCHEMA_PREFIX, Recorder
from grasp_operator.replay import raw_messages
from grasp_ops.launch import Proc, start_router
from grasp_runtime.config import make_config

PY = sys.executable
FOXGLOVE = {  # the Foxglove channels a recording may hold: their schema, all SDK-written
    "/camera": "foxglove.RawImage",
    "/camera/compressed": "foxglove.CompressedImage",
    "/detections": "foxglove.ImageAnnotations",
    "/joints": "foxglove.JointStates",
    "/tf": "foxglove.FrameTransforms",
    "/log": "foxglove.Log",
    "/liveliness": "foxglove.Log",
}


def pb_fields(b: bytes) -> dict[int, list]:
    """The top-level fields of a protobuf message (enough wire format to check the SDK's)."""
    out, i = {}, 0

    def varint(i: int) -> tuple[int, int]:
        v, s = 0, 0
        while True:
            c = b[i]
            i, v, s = i + 1, v | (c & 0x7F) << s, s + 7
            if not c & 0x80:
                return v, i

    while i < len(b):
        tag, i = varint(i)
        field, wire = tag >> 3, tag & 7
        if wire == 0:
            v, i = varint(i)
        elif wire == 1:
            v, i = struct.unpack_from("<d", b, i)[0], i + 8
        elif wire == 5:
            v, i = struct.unpack_from("<I", b, i)[0], i + 4
        else:
            assert wire == 2, f"wire type {wire}"
            n, i = varint(i)
            v, i = b[i : i + n], i + n
        out.setdefault(field, []).append(v)
    return out


def _by_topic(path) -> dict[str, list[tuple[str, str, bytes]]]:
    """topic: [(schema name, message encoding, data)] of every message of a recording."""
    out: dict[str, list] = {}
    with path.open("rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(
                (schema.name, channel.message_encoding, msg.data)
            )
    return out


def test_views_write_the_sdk_typed_schemas_and_the_exact_payloads(tmp_path):
    """No stack: each kind of bus message through the recorder, read back field by field."""
    cam = CameraModel(
        fx=200.0, fy=200.0, cx=112.0, cy=112.0, width=224, height=224,
        position=[0.0, 0.0, 0.5], rotation=[1, 0, 0, 0, 1, 0, 0, 0, 1],
    )  # fmt: skip
    rgb = np.random.default_rng(0).integers(0, 255, (224, 224, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", rgb)[1].tobytes()
    now = time.time()

    def frame(image: Image) -> Frame:
        return Frame(
            seq=1, stamp=now, sim_time=0.0, image=image, camera=cam, arm_q=[0.0] * 4, scene_seed=1
        )

    msgs = [
        ("Frame", frame(Image(width=224, height=224, data=rgb.tobytes()))),
        ("Frame", frame(Image(width=224, height=224, encoding="jpeg", data=jpeg))),
        (
            "RobotState",
            RobotState(
                stamp=now,
                sim_time=0.0,
                joints=["shoulder", "elbow"],
                q=[0.1, 0.2],
                qd=[0.0, 0.0],
                gripper="two",
                gripper_opening=0.03,
                fault="stopped: joint limit",
            ),
        ),  # fmt: skip
        (
            "DetectReply",
            DetectReply(
                detections=[Detection(label="toroid", score=0.9, box=[1.0, 2.0, 30.0, 40.0])],
                model="m",
            ),
        ),  # fmt: skip
    ]
    rec = Recorder(tmp_path / "views.mcap")
    for i, (typ, m) in enumerate(msgs):
        data = encode(m)
        rec.write_raw(f"grasp/test/v3/{i}", typ, data, time.time_ns())
        rec.derived(f"grasp/test/v3/{i}", typ, data, time.time_ns())
    rec.close()
    got = _by_topic(tmp_path / "views.mcap")
    for i, (typ, m) in enumerate(msgs):  # the exact payloads, with their type in the schema
        assert got[f"grasp/test/v3/{i}"] == [(SCHEMA_PREFIX + typ, "msgpack", encode(m))]
    assert f"grasp.{keys.VERSION}." == SCHEMA_PREFIX
    assert set(got) - {f"grasp/test/v3/{i}" for i in range(len(msgs))} == {
        "/camera", "/camera/compressed", "/joints", "/log", "/detections",
    }  # fmt: skip
    for topic in ("/camera", "/camera/compressed", "/joints", "/log", "/detections"):
        [(schema, enc, _)] = got[topic]
        assert (schema, enc) == (FOXGLOVE[topic], "protobuf"), topic
    raw = pb_fields(got["/camera"][0][2])  # RawImage: width 2, height 3, encoding 4, step 5
    assert raw[2] == [224] and raw[3] == [224] and raw[4] == [b"rgb8"] and raw[5] == [672]
    assert raw[6] == [rgb.tobytes()] and raw[7] == [b"gripper_cam"]  # data, frame_id
    jp = pb_fields(got["/camera/compressed"][0][2])  # CompressedImage: data 2, format 3
    assert jp[2] == [jpeg] and jp[3] == [b"jpeg"]
    joints = [pb_fields(j) for j in pb_fields(got["/joints"][0][2])[2]]  # name 1, position 2
    assert [(j[1][0], j[2][0]) for j in joints] == [
        (b"shoulder", 0.1), (b"elbow", 0.2), (b"gripper_opening", 0.03),
    ]  # fmt: skip
    log = pb_fields(got["/log"][0][2])  # Log: level 2 (4 = error), message 3, name 4
    assert log[2] == [4] and log[3] == [b"stopped: joint limit"] and log[4] == [b"grasp-sim"]
    ann = pb_fields(got["/detections"][0][2])  # ImageAnnotations: points 2, texts 3
    assert len(ann[2]) == 1 and b"toroid 0.90" in ann[3][0]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("record"), sim_rate=15)
    yield s
    s.close()


@pytest.fixture(scope="module")
def recording(stack, tmp_path_factory):
    """A pick of the parallelepiped recorded at 15 Hz, the recorder stopped with SIGINT."""
    out = tmp_path_factory.mktemp("mcap") / "pick.mcap"
    log = out.with_suffix(".log")
    rec = Proc(
        [PY, "-m", "grasp_operator", "-e", stack.endpoint, "record", str(out)], log_path=str(log)
    )
    deadline = time.monotonic() + 30
    while "recording into" not in rec.log():
        assert rec.alive() and time.monotonic() < deadline, rec.log()
        time.sleep(0.1)
    time.sleep(1.0)
    stack.reset(5300)
    res = stack.pick("parallelepiped", place_back=False)
    assert res.success, res.error
    time.sleep(1.0)  # a service taps a query just after replying: let the grasp's tap land
    os.kill(rec.pid, signal.SIGINT)  # mid-write: frames keep arriving at 15 Hz
    assert rec.proc.wait(timeout=10) == 0, rec.log()
    rec.stop()
    return out


def test_a_recorded_pick_has_every_channel_and_foxglove_schemas(recording):
    with recording.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary: the file was not finished"
        chans = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        by_topic = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
    for topic, schema in chans.items():  # typed Foxglove schemas or exact payloads, no JSON
        if topic.startswith("/"):
            assert (schema, encodings[topic]) == (FOXGLOVE[topic], "protobuf"), topic
        else:
            assert schema.startswith(SCHEMA_PREFIX) and encodings[topic] == "msgpack", topic
    assert chans[keys.SIM_FRAME] == "grasp.v3.Frame" and by_topic[keys.SIM_FRAME] > 10
    assert chans[keys.SIM_STATE] == "grasp.v3.RobotState"
    for tapped in (
        "grasp/sim/v3/tap/execute",
        "grasp/sim/v3/tap/gripper",
        "grasp/planner/v3/tap/grasp",
        "grasp/detector/v3/tap/detect-priority",  # the planner asks on the arm's lane
        "grasp/angle/v3/tap/estimate",
    ):
        assert chans.get(tapped) == "grasp.v3.Tap", (tapped, sorted(chans))
    assert chans[keys.PLANNER_PROGRESS] == "grasp.v3.PickProgress"
    assert chans["/camera"] == "foxglove.RawImage" and by_topic["/camera"] > 10
    assert chans["/detections"] == "foxglove.ImageAnnotations" and by_topic["/detections"] >= 2
    assert chans["/joints"] == "foxglove.JointStates" and "/liveliness" in chans
    assert chans["/tf"] == "foxglove.FrameTransforms" and by_topic["/tf"] > 5
    frames = [
        decode(d, Frame).image.data for _, _, _, d in raw_messages(recording, {keys.SIM_FRAME})
    ]
    images = [pb_fields(d)[6][0] for _, _, d in _by_topic(recording)["/camera"]]
    assert set(frames) <= set(images)  # /camera shows the streamed pixels as they were sent
    picks = [
        decode(d, Tap) for _, _, _, d in raw_messages(recording, {"grasp/planner/v3/tap/grasp"})
    ]
    result = decode(picks[-1].reply, GraspResult)
    assert result.success and result.object == "parallelepiped"
    moves = list(raw_messages(recording, {"grasp/sim/v3/tap/execute"}))
    assert len(moves) >= 3  # observe/refine looks, approach, lift: every trajectory sent


def test_replay_gives_byte_identical_frames(recording, tmp_path):
    recorded = [d for _, _, _, d in raw_messages(recording, {keys.SIM_FRAME})]
    ep, router = start_router(str(tmp_path / "router.log"))  # a clean bus: no live sim
    try:
        got = []
        with zenoh.open(make_config(connect=[ep], connect_timeout=10)) as s:
            sub = s.declare_subscriber(
                keys.SIM_FRAME, lambda x: got.append((x.payload.to_bytes(), str(x.encoding)))
            )
            time.sleep(0.5)
            r = subprocess.run(
                [
                    PY,
                    "-m",
                    "grasp_operator",
                    "-e",
                    ep,
                    "--json",
                    "replay",
                    str(recording),
                    "--fast",
                ],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert r.returncode == 0, r.stderr
            deadline = time.monotonic() + 10
            while len(got) < len(recorded) and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
        assert [g for g, _ in got] == recorded
        assert {e for _, e in got} == {"application/msgpack;grasp.v3.Frame"}
    finally:
        router.stop()


def _compare(stack, recording):
    r = subprocess.run(
        [
            PY,
            "-m",
            "grasp_operator",
            "-e",
            stack.endpoint,
            "--json",
            "replay",
            str(recording),
            "--compare",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_compare_agrees_with_the_same_detector_and_flags_another(stack, recording):
    same = _compare(stack, recording)
    assert same["frames_compared"] >= 2 and not same["differs"], same
    assert same["by_class"]["parallelepiped"]["matched"] >= 2
    assert same["by_class"]["parallelepiped"]["mean_iou"] == pytest.approx(1.0, abs=1e-3)
    stack.detector.stop()
    stack.detector = stack.start_detector("classic")
    other = _compare(stack, recording)
    assert other["differs"] and other["current_model"] != same["current_model"], other


def test_grasp_view_serves_the_bus_to_foxglove_clients(stack, tmp_path):
    """A Foxglove WebSocket client sees the same channels and gets live camera messages."""
    from websockets.sync.client import connect

    from grasp_ops.launch import free_port, wait_port

    port = free_port()
    view = Proc(
        [
            PY,
            "-m",
            "grasp_operator",
            "-e",
            stack.endpoint,
            "view",
            "--port",
            str(port),
            "--seconds",
            "60",
        ],
        log_path=str(tmp_path / "view.log"),
    )
    try:
        wait_port(port, timeout=30)
        time.sleep(1.0)  # the first frames create the channels
        with connect(
            f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]
        ) as ws:
            chans, deadline = {}, time.monotonic() + 15
            while not {"/camera", keys.SIM_FRAME} <= set(chans) and time.monotonic() < deadline:
                m = ws.recv(timeout=5)
                if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                    chans |= {c["topic"]: c for c in json.loads(m)["channels"]}
            assert chans["/camera"]["schemaName"] == "foxglove.RawImage", chans.keys()
            assert chans[keys.SIM_FRAME]["schemaName"] == "grasp.v3.Frame"
            sub = {
                "op": "subscribe",
                "subscriptions": [{"id": 1, "channelId": chans["/camera"]["id"]}],
            }
            ws.send(json.dumps(sub))
            while True:
                m = ws.recv(timeout=10)
                if isinstance(m, bytes) and m[0] == 1:  # message data
                    sub_id = struct.unpack("<I", m[1:5])[0]
                    body = pb_fields(m[13:])  # a foxglove.RawImage in protobuf
                    break
            assert chans["/camera"]["encoding"] == "protobuf"
            assert sub_id == 1 and body[2] == [224] and body[4] == [b"rgb8"]
            assert len(body[6][0]) == 224 * 224 * 3
    finally:
        view.stop()
