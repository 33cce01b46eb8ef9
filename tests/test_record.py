"""grasp record / replay with real processes: a recorded pick, read back, replayed, compared."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh
from mcap.reader import make_reader
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.messages import GraspResult, Tap, decode
from grasp_operator.replay import raw_messages
from grasp_ops.launch import Proc, start_router
from grasp_runtime.config import make_config

PY = sys.executable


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
        counts = summary.statistics.channel_message_counts
        by_topic = {c.topic: counts.get(cid, 0) for cid, c in summary.channels.items()}
    assert chans[keys.SIM_FRAME] == "grasp.v3.Frame" and by_topic[keys.SIM_FRAME] > 10
    assert chans[keys.SIM_STATE] == "grasp.v3.RobotState"
    for tapped in (
        "grasp/sim/v3/tap/execute",
        "grasp/sim/v3/tap/gripper",
        "grasp/planner/v3/tap/grasp",
        "grasp/detector/v3/tap/detect",
        "grasp/angle/v3/tap/estimate",
    ):
        assert chans.get(tapped) == "grasp.v3.Tap", (tapped, sorted(chans))
    assert chans[keys.PLANNER_PROGRESS] == "grasp.v3.PickProgress"
    assert chans["/camera"] == "foxglove.RawImage" and by_topic["/camera"] > 10
    assert chans["/detections"] == "foxglove.ImageAnnotations" and by_topic["/detections"] >= 2
    assert chans["/joints"] == "zgrasp.JointState" and "/liveliness" in chans
    assert chans["/tf"] == "foxglove.FrameTransforms" and by_topic["/tf"] > 5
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
    import struct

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
                    body = json.loads(m[13:])
                    break
            assert sub_id == 1 and body["width"] == 224 and body["encoding"] == "rgb8"
    finally:
        view.stop()
