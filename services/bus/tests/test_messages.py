import math

import msgspec
import numpy as np
import pytest

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    GRIPPER_NAMES,
    OBJECT_NAMES,
    CaptureRequest,
    DetectRequest,
    ExecuteRequest,
    GraspRequest,
    GripperRequest,
    Image,
    ResetRequest,
    RobotDescription,
    TruthRequest,
    decode,
    encode,
)


def test_keys_are_versioned_and_parse():
    assert keys.SIM_FRAME == "grasp/sim/v3/frame"
    assert keys.parse("grasp/detector/v3/detect") == ("detector", "v3", "detect")
    assert keys.alive("sim") == "grasp/sim/v3/alive/**"
    assert keys.alive("sim", "abc") == "grasp/sim/v3/alive/abc"
    with pytest.raises(ValueError, match="not of the form"):
        keys.parse("other/sim/v2")


def test_round_trip_keeps_every_field():
    img = Image.from_array(np.arange(12, dtype=np.uint8).reshape(2, 2, 3), stamp=1.5)
    back = decode(encode(DetectRequest(image=img, seq=7)), DetectRequest)
    assert back.seq == 7 and back.image.stamp == 1.5
    assert back.image == img and back.image.data == np.arange(12, dtype=np.uint8).tobytes()


def test_unknown_field_is_rejected_with_its_name():
    raw = msgspec.msgpack.encode({"command": "open", "force": 3})
    with pytest.raises(BusError) as e:
        decode(raw, GripperRequest)
    assert e.value.code == ErrorCode.BAD_REQUEST and "force" in e.value.message


def test_wrong_type_and_garbage_are_bad_requests():
    with pytest.raises(BusError, match="GripperRequest"):
        decode(msgspec.msgpack.encode({"command": 5}), GripperRequest)
    with pytest.raises(BusError, match="not a valid"):
        decode(b"\xc1\xc1garbage", GripperRequest)


def test_empty_payload_means_defaults_only_when_all_fields_default():
    assert decode(b"", CaptureRequest).encoding == "rgb8"
    assert isinstance(decode(b"", TruthRequest), TruthRequest)
    with pytest.raises(BusError, match="empty payload"):
        decode(b"", GripperRequest)


def test_image_byte_count_must_match_size():
    img = Image(width=4, height=4, encoding="rgb8", data=b"\0" * 47)
    with pytest.raises(BusError, match="needs 48 bytes, got 47"):
        decode(encode(DetectRequest(image=img)), DetectRequest)
    bad_enc = Image(width=2, height=2, encoding="bgr16", data=b"\0" * 12)
    with pytest.raises(BusError, match="encoding 'bgr16'"):
        decode(encode(DetectRequest(image=bad_enc)), DetectRequest)


def test_trajectory_validation():
    lease = {"owner": ["grasp/planner/v3/alive/abc"], "motion_id": "m1"}
    ok = ExecuteRequest(points=[[0.0, 0.0, 0.0, 0.0]], dt=0.01, **lease)
    assert decode(encode(ok), ExecuteRequest).points == [[0.0, 0.0, 0.0, 0.0]]
    for bad, msg in [
        (ExecuteRequest(points=[[0.0, math.nan, 0.0, 0.0]], dt=0.01, **lease), "NaN"),
        (ExecuteRequest(points=[[0.0, 0.0, 0.0]], dt=0.01, **lease), "point 0 has 3 values"),
        (ExecuteRequest(points=[], dt=0.01, **lease), "no points"),
        (ExecuteRequest(points=[[0.0] * 4], dt=-1.0, **lease), "dt must be"),
        (ExecuteRequest(points=[[0.0] * 4], dt=0.01), "a motion needs an owner"),
        (
            ExecuteRequest(points=[[0.0] * 4], dt=0.01, owner=["grasp/**"], motion_id="m"),
            "not a liveliness key",
        ),
        (ExecuteRequest(points=[[0.0] * 4], dt=0.01, owner=lease["owner"]), "motion_id"),
    ]:
        with pytest.raises(BusError, match=msg):
            decode(encode(bad), ExecuteRequest)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_numbers_are_refused_in_every_message(value):
    img = Image.from_array(np.zeros((2, 2, 3), np.uint8), stamp=value)
    with pytest.raises(BusError, match=r"DetectRequest.image.stamp is NaN or infinity"):
        decode(encode(DetectRequest(image=img)), DetectRequest)
    with pytest.raises(BusError, match="hold_s is NaN or infinity"):
        decode(encode(GraspRequest(object="toroid", hold_s=value)), GraspRequest)
    pose = ResetRequest(seed=1, poses={"cylinder": [0.3, value, 0.0]})
    with pytest.raises(BusError, match=r"poses\['cylinder'\]\[1\]"):
        decode(encode(pose), ResetRequest)


def test_reset_request_bounds():
    with pytest.raises(BusError, match="distractors"):
        decode(encode(ResetRequest(seed=1, distractors=99)), ResetRequest)
    assert decode(encode(ResetRequest(seed=3)), ResetRequest).gripper is None
    with pytest.raises(BusError, match="unknown gripper"):
        decode(encode(ResetRequest(seed=1, gripper="four")), ResetRequest)
    with pytest.raises(BusError, match="unknown object"):
        decode(encode(ResetRequest(seed=1, objects=["cube"])), ResetRequest)


def test_robot_description_is_typed_and_checked():
    from pathlib import Path

    fixture = Path(__file__).parents[2] / "robotics" / "tests" / "data" / "scara_description.json"
    raw = fixture.read_bytes()
    desc = msgspec.json.decode(raw, type=RobotDescription)
    back = decode(encode(desc), RobotDescription)
    assert back == desc and back.mounted.name == back.gripper
    assert [o.name for o in back.objects] == list(OBJECT_NAMES)
    assert sorted(g.name for g in back.grippers) == sorted(GRIPPER_NAMES)
    with pytest.raises(BusError, match="unknown object"):
        bad = msgspec.structs.replace(desc, objects=[*desc.objects[:2], desc.objects[2]])
        bad.objects[2] = msgspec.structs.replace(bad.objects[2], name="cube")
        decode(encode(bad), RobotDescription)
    with pytest.raises(BusError, match="not a valid RobotDescription"):
        decode(encode({**msgspec.to_builtins(desc), "params": {}}), RobotDescription)


def test_detect_request_for_a_frame_carries_the_camera():
    """v3: the request carries the Frame's whole CameraModel; its height is read from the pose
    (world z = 0 is the table top), and a camera that cannot have taken the image is refused."""
    from grasp_bus.messages import CameraModel, Frame, camera_height

    img = Image.from_array(np.zeros((4, 4, 3), np.uint8))
    cam = CameraModel(fx=200, fy=200, cx=2, cy=2, width=4, height=4,
                      position=[0.1, -0.2, 0.37], rotation=[1, 0, 0, 0, -1, 0, 0, 0, -1])  # fmt: skip
    frame = Frame(seq=9, stamp=0.0, sim_time=0.0, image=img, camera=cam, arm_q=[0] * 4,
                  scene_seed=1)  # fmt: skip
    req = DetectRequest.for_frame(frame, min_score=0.3)
    assert (req.seq, req.min_score, req.camera) == (9, 0.3, cam)
    assert camera_height(decode(encode(req), DetectRequest).camera) == 0.37
    assert decode(encode(DetectRequest(image=img)), DetectRequest).camera is None  # plain client
    for z in (0.0, -1.0, 11.0):
        bad = msgspec.structs.replace(cam, position=[0.1, -0.2, z])
        with pytest.raises(BusError, match=r"height above the table must lie in \(0, 10.0\] m"):
            decode(encode(DetectRequest(image=img, camera=bad)), DetectRequest)
    with pytest.raises(BusError, match="the camera is 8x4 but the image is 4x4"):
        wide = msgspec.structs.replace(cam, width=8)
        decode(encode(DetectRequest(image=img, camera=wide)), DetectRequest)
