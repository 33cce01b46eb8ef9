"""The whole pick over Zenoh: router, sim, detector, angle and planner as real processes."""

import os
import signal
import subprocess
import sys
import threading
import time

import msgspec
import numpy as np
import pytest
from stacks import PICK_TIMEOUT, LocalStack

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    GraspRequest,
    GraspResult,
    PickProgress,
    RobotDescription,
    decode,
)
from grasp_runtime.client import call, call_retry

DETECTOR = os.environ.get("GRASP_TEST_DETECTOR", "faster-rcnn")  # the default detector


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("stack"))
    yield s
    s.close()


def _explain(res):
    return f"{res.error} stages={[(st.name, st.ok, st.detail) for st in res.stages]}"


@pytest.mark.parametrize("gripper", ["two", "three"])
@pytest.mark.parametrize("obj", ["cylinder", "parallelepiped", "toroid"])
def test_each_object_with_each_gripper(stack, obj, gripper):
    seed = 3100 + 10 * ["cylinder", "parallelepiped", "toroid"].index(obj) + len(gripper)
    stack.reset(seed, gripper=gripper)
    res = stack.pick(obj, place_back=False)
    assert res.success, _explain(res)
    assert res.gripper == gripper and res.held == obj
    assert stack.lifted(obj) > 0.08
    names = [st.name for st in res.stages]
    assert names[:4] == ["describe", "observe", "detect", "locate"] and names[-1] == "lift"
    assert res.models["detector"] and (obj != "parallelepiped" or res.models["angle"])


def test_pick_with_tool_change_and_place_back(stack):
    stack.reset(3300, gripper="two")
    res = stack.pick("cylinder", gripper="three")
    assert res.success and res.gripper == "three", _explain(res)
    assert abs(stack.lifted("cylinder")) < 0.01  # put back down
    assert any("tool change" in st.detail for st in res.stages)


def test_object_out_of_reach_is_refused_without_motion(stack):
    stack.reset(3400, gripper="two", poses={"cylinder": [0.555, 0.13, 0.0]})  # r = 0.570 m, in view
    q_obs = call_retry(stack.session, keys.SIM_ROBOT, None, RobotDescription).observation_pose
    res = stack.pick("cylinder")
    assert not res.success and res.error.code == "out_of_limits", _explain(res)
    assert "out of reach" in res.error.message and "annulus" in res.error.message
    assert [st.name for st in res.stages][-1] == "locate"
    # the arm only went to look: it stays at the observation pose, never approached
    assert np.allclose(stack.arm_q(), q_obs, atol=2e-3), (
        "the arm moved towards an unreachable object"
    )


class TruthDetector:
    """A detector of the search test's own, served on the bus: boxes from the sim's ground
    truth (each object's bounding box projected through the request's camera), the target
    withheld from the first ``withhold`` requests, so the planner must look again whatever
    the served weights see."""

    def __init__(self, session, target: str, withhold: int = 1) -> None:
        from grasp_bus import limits
        from grasp_bus.messages import DetectRequest
        from grasp_runtime.server import Handler, Service

        self.session, self.target, self.withhold = session, target, withhold
        self.replies: list[list[str]] = []  # the labels answered, request by request
        limit = limits.request_limit("detector", "detect")
        # the planner asks on the arm's lane (detect-priority); other clients on detect
        handler = Handler(DetectRequest, self.detect, max_payload=limit)
        handlers = {"detect": handler, "detect-priority": handler}
        self.service = Service(session, "detector", handlers)

    @staticmethod
    def corners(o) -> np.ndarray:
        """The 8 corners of an object's bounding box in the world (sizes as TruthReply has)."""
        if o.kind == "cylinder":
            half = [o.size[0], o.size[0], o.size[1] / 2]
        elif o.kind == "toroid":
            half = [o.size[0] + o.size[1]] * 2 + [o.size[1]]
        else:
            half = [v / 2 for v in o.size[:3]]
        c, s_ = np.cos(o.yaw), np.sin(o.yaw)
        rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        return np.asarray(o.position) + (signs * half) @ rot.T

    def detect(self, req):
        from grasp_bus.messages import Detection, DetectReply, TruthReply
        from grasp_planner.camera import world_to_pixel

        if req.camera is None:
            raise BusError(ErrorCode.BAD_REQUEST, "the truth detector needs the camera")
        cam = req.camera
        truth = call(self.session, keys.SIM_TRUTH, None, TruthReply, timeout=5)
        dets = []
        for o in truth.objects:
            if o.kind != o.name or (o.name == self.target and len(self.replies) < self.withhold):
                continue  # a distractor, or the target withheld
            try:
                uv = np.array([world_to_pixel(cam, p) for p in self.corners(o)])
                u0, v0 = world_to_pixel(cam, np.asarray(o.position))
            except ValueError:  # behind the camera
                continue
            if not (0 <= u0 < cam.width and 0 <= v0 < cam.height):
                continue
            lo = np.maximum(uv.min(axis=0), 0.0)
            hi = np.minimum(uv.max(axis=0), [cam.width, cam.height])
            box = [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]
            dets.append(Detection(label=o.name, score=0.99, box=box))
        self.replies.append([d.label for d in dets])
        return DetectReply(detections=dets, model="truth-test", seq=req.seq)

    def close(self) -> None:
        self.service.close()


def test_a_target_missed_from_the_observation_pose_is_found_by_looking_again(stack):
    """The planner's search (grasp_planner.search): the test's own detector answers from the
    sim's ground truth but withholds the cylinder from the first look, so the first frame
    shows no cylinder; the planner looks over the workspace quarters, finds it, and picks it.
    """
    stack.detector.stop()
    truth = TruthDetector(stack.open(), "cylinder")
    try:
        stack.reset(130028, gripper="two")
        res = stack.pick("cylinder", place_back=False)
        assert res.success, _explain(res)
        assert res.models["detector"] == "truth-test", res.models
        assert "cylinder" not in truth.replies[0], truth.replies  # withheld from the first look
        look = next(i for i, labels in enumerate(truth.replies) if "cylinder" in labels) + 1
        detect = next(st for st in res.stages if st.name == "detect")
        assert f"found on look {look}, over the workspace quarter" in detect.detail, detect
        assert stack.lifted("cylinder") > 0.05
    finally:
        truth.close()
        truth.session.close()
        stack.detector = stack.start_detector(DETECTOR)


def test_missing_object_is_looked_for_across_the_workspace_then_a_clear_error(stack):
    stack.reset(3500, objects=["toroid"])
    res = stack.pick("cylinder")
    assert not res.success and res.error.code == "not_found", _explain(res)
    msg = res.error.message
    assert "no cylinder found from the observation pose nor from 4 more looks" in msg, msg
    assert msg.count("over the workspace quarter at") == 4, msg
    assert "first look: no cylinder in view (the detector saw: toroid" in msg, msg
    assert [st.name for st in res.stages][-1] == "detect"
    # the arm rests where the last look left it: nothing moves after the failure
    q1 = stack.arm_q()
    time.sleep(0.5)
    assert np.allclose(stack.arm_q(), q1, atol=1e-4)


@pytest.mark.parametrize(
    "payload,text",
    [
        (b"\x00\x01garbage", "not a valid GraspRequest"),
        (msgspec.msgpack.encode({"object": "banana"}), "unknown object 'banana'"),
        (msgspec.msgpack.encode({"object": "toroid", "speed": 3}), "unknown field"),
        (msgspec.msgpack.encode({"object": "toroid", "gripper": "five"}), "unknown gripper"),
    ],
)
def test_garbage_to_the_planner_gets_error_replies(stack, payload, text):
    with pytest.raises(BusError) as e:
        call(stack.session, keys.PLANNER_GRASP, None, GraspResult, timeout=10, payload=payload)
    assert e.value.code == ErrorCode.BAD_REQUEST and text in e.value.message
    assert stack.planner.alive()


def test_detector_swapped_live_for_the_classic_one(stack):
    stack.detector.stop()
    stack.detector = stack.start_detector("classic")
    try:
        for i, obj in enumerate(["cylinder", "toroid"]):
            stack.reset(3600 + i)
            res = stack.pick(obj, place_back=False)
            assert res.success, _explain(res)
            assert res.models["detector"].startswith("classic")
        assert stack.sim.alive() and stack.planner.alive()
    finally:
        stack.detector.stop()
        stack.detector = stack.start_detector(DETECTOR)


@pytest.fixture(scope="module")
def rt_stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("rt"), pace="realtime")
    yield s
    s.close()


def test_detector_killed_mid_pick_then_restarted(rt_stack):
    s = rt_stack
    s.reset(3700)
    box = {}
    refine = threading.Event()

    def on_progress(sample):
        p = decode(sample.payload.to_bytes(), PickProgress)
        if p.stage == "refine" and p.event == "start":
            refine.set()

    sub = s.session.declare_subscriber(keys.PLANNER_PROGRESS, on_progress)
    t = threading.Thread(target=lambda: box.setdefault("res", s.pick("cylinder", place_back=False)))
    t.start()
    assert refine.wait(PICK_TIMEOUT), "the pick never began its second look"
    sub.undeclare()
    os.kill(s.detector.pid, signal.SIGKILL)  # before the second look's detect
    killed = time.monotonic()
    t.join(PICK_TIMEOUT)
    res = box["res"]
    assert time.monotonic() - killed < 10
    assert not res.success and res.error.code in ("no_reply", "timeout"), _explain(res)
    assert "detector" in res.error.message
    q = s.arm_q()
    time.sleep(0.5)
    assert np.allclose(s.arm_q(), q, atol=1e-4), "the arm keeps moving after the failure"
    s.detector.stop()
    s.detector = s.start_detector(DETECTOR)
    res = s.pick("cylinder")
    assert res.success, _explain(res)


def test_second_pick_while_busy_gets_busy(rt_stack):
    s = rt_stack
    s.reset(3800)
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("res", s.pick("toroid")))
    t.start()
    time.sleep(0.5)
    with pytest.raises(BusError) as e:
        call(
            s.session, keys.PLANNER_GRASP, GraspRequest(object="cylinder"), GraspResult, timeout=10
        )
    t.join(PICK_TIMEOUT)
    assert e.value.code == ErrorCode.BUSY and "busy picking the toroid" in e.value.message
    assert box["res"].success, _explain(box["res"])


def test_operator_cli_pick(stack):
    stack.reset(3900, gripper="two")
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "-e", stack.endpoint, "--json", "pick", "toroid"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert '"success": true' in r.stdout
    stack.reset(3901, objects=["toroid"])
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "-e", stack.endpoint, "pick", "cylinder"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and "no cylinder in view" in r.stderr
