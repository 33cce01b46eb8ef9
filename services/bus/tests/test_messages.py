import math

import msgspec
import numpy as np
import pytest

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    CaptureRequest,
    DetectRequest,
    ExecuteRequest,
    GripperRequest,
    Image,
    ResetRequest,
    TruthRequest,
    decode,
    encode,
)


def test_keys_are_versioned_and_parse():
    assert keys.SIM_FRAME == "grasp/sim/v1/frame"
    assert keys.parse("grasp/detector/v1/detect") == ("detector", "v1", "detect")
    assert keys.alive("sim") == "grasp/sim/v1/alive/**"
    assert keys.alive("sim", "abc") == "grasp/sim/v1/alive/abc"
    with pytest.raises(ValueError, match="not of the form"):
        keys.parse("other/sim/v1")


def test_round_trip_keeps_every_field():
    img = Image.from_array(np.arange(12, dtype=np.uint8).reshape(2, 2, 3), stamp=1.5)
    back = decode(encode(DetectRequest(image=img, seq=7)), DetectRequest)
    assert back.seq == 7 and back.image.stamp == 1.5
    assert np.array_equal(back.image.to_array(), img.to_array())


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
    ok = ExecuteRequest(points=[[0.0, 0.0, 0.0, 0.0]], dt=0.01)
    assert decode(encode(ok), ExecuteRequest).points == [[0.0, 0.0, 0.0, 0.0]]
    for bad, msg in [
        (ExecuteRequest(points=[[0.0, math.nan, 0.0, 0.0]], dt=0.01), "NaN"),
        (ExecuteRequest(points=[[0.0, 0.0, 0.0]], dt=0.01), "point 0 has 3 values"),
        (ExecuteRequest(points=[], dt=0.01), "no points"),
        (ExecuteRequest(points=[[0.0] * 4], dt=-1.0), "dt must be"),
    ]:
        with pytest.raises(BusError, match=msg):
            decode(encode(bad), ExecuteRequest)


def test_reset_request_bounds():
    with pytest.raises(BusError, match="distractors"):
        decode(encode(ResetRequest(seed=1, distractors=99)), ResetRequest)
    assert decode(encode(ResetRequest(seed=3)), ResetRequest).gripper is None
