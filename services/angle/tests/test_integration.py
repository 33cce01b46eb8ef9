"""grasp-angle as a process on a real router: estimate, bad inputs, reload."""

import numpy as np
import pytest

from grasp_angle.bench import synthetic_crop
from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    Image,
    ReloadReply,
    ReloadRequest,
    encode,
)
from grasp_ops.testing import start_service
from grasp_robotics.crops import binarize
from grasp_runtime.client import call, call_retry


@pytest.fixture(scope="module")
def angle_service(router, tmp_path_factory):
    proc = start_service(
        "grasp_angle.main", router, "angle", [], str(tmp_path_factory.mktemp("angle"))
    )
    yield proc
    proc.stop()


def _estimate(session, img, kind="rgb"):
    return call(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=Image.from_array(img), input=kind),
        AngleReply,
        timeout=10,
    )


def test_estimate(angle_service, session):
    crop = synthetic_crop(62.0)
    rep = call_retry(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=Image.from_array(crop)),
        AngleReply,
        timeout=10,
    )
    assert abs((rep.angle_deg - 62.0 + 90) % 180 - 90) < 5 and rep.model.startswith("angle-rgb-")
    rep = _estimate(session, binarize(crop), "binary")
    assert abs((rep.angle_deg - 62.0 + 90) % 180 - 90) < 5 and rep.model.startswith("angle-binary-")


def _raw_request(image_fields, input_kind="rgb"):
    return encode(AngleRequest(image=Image(**image_fields), input=input_kind))


CROP = synthetic_crop(30.0)


@pytest.mark.parametrize(
    "payload,code,text",
    [
        (
            _raw_request({"width": 50, "height": 50, "data": CROP.tobytes()[:-7]}),
            ErrorCode.BAD_REQUEST,
            "needs 7500 bytes, got 7493",
        ),
        (
            _raw_request({"width": 50, "height": 50, "encoding": "mono8", "data": bytes(2500)}),
            ErrorCode.BAD_REQUEST,
            "takes rgb8 or jpeg crops, got mono8",
        ),
        (
            _raw_request({"width": 50, "height": 50, "data": CROP.tobytes()}, "binary"),
            ErrorCode.BAD_REQUEST,
            "takes mono8 crops, got rgb8",
        ),
        (
            _raw_request({"width": 50, "height": 50, "data": CROP.tobytes()}, "depth"),
            ErrorCode.BAD_REQUEST,
            "input 'depth' not one of rgb, binary",
        ),
        (
            _raw_request({"width": 50, "height": 50, "encoding": "jpeg", "data": b"\xff\xd8junk"}),
            ErrorCode.BAD_REQUEST,
            "JPEG data does not decode",
        ),
        (
            _raw_request(
                {"width": 2000, "height": 2000, "encoding": "mono8", "data": bytes(4_000_000)},
                "binary",
            ),
            ErrorCode.PAYLOAD_TOO_LARGE,
            "exceeds the",
        ),
        (b"\x01garbage", ErrorCode.BAD_REQUEST, "not a valid AngleRequest"),
    ],
)
def test_bad_inputs_get_clear_errors_and_service_keeps_serving(
    angle_service, session, payload, code, text
):
    with pytest.raises(BusError) as err:
        call(session, keys.ANGLE_ESTIMATE, None, AngleReply, payload=payload, timeout=10)
    assert err.value.code == code and text in err.value.message
    assert "grasp-angle" in err.value.message
    assert angle_service.alive()
    assert 0 <= _estimate(session, CROP).angle_deg < 180


def test_reload(angle_service, session, make_ckpt, tmp_path):
    before = _estimate(session, CROP).model
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"PK\x03\x04 half a zip")
    with pytest.raises(BusError) as err:
        call(session, keys.ANGLE_RELOAD, ReloadRequest(path=str(broken)), ReloadReply, timeout=10)
    assert err.value.code == ErrorCode.BAD_REQUEST
    assert (
        "refused checkpoint" in err.value.message and f"still serving {before}" in err.value.message
    )
    assert _estimate(session, CROP).model == before

    good = make_ckpt("rgb", name="fresh.pt", seed=7)
    rep = call(session, keys.ANGLE_RELOAD, ReloadRequest(path=str(good)), ReloadReply, timeout=10)
    assert rep.previous == before and rep.model != before and rep.input == "rgb"
    assert _estimate(session, CROP).model == rep.model
    # the binary model was not touched
    assert _estimate(session, binarize(CROP), "binary").model.startswith("angle-binary-")
    # put the shipped one back for other tests in this session
    from grasp_angle.model import DEFAULT_WEIGHTS

    back = call(
        session,
        keys.ANGLE_RELOAD,
        ReloadRequest(path=str(DEFAULT_WEIGHTS["rgb"])),
        ReloadReply,
        timeout=10,
    )
    assert back.model == before
    assert np.isfinite(_estimate(session, CROP).angle_deg)
