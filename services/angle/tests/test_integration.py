"""grasp-angle as a process on a real router: estimate, bad inputs, reload."""

import hashlib

import numpy as np
import pytest

from grasp_angle.bench import synthetic_crop
from grasp_angle.service import whole_image_box
from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    MAX_CHECKPOINT,
    AngleReply,
    AngleRequest,
    AuditReply,
    AuditRequest,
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
    """The angle of a crop sent whole (the box whose square crop is the whole image)."""
    box = whole_image_box(img.shape[1], img.shape[0])
    return call(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=Image.from_array(img), box=box, input=kind),
        AngleReply,
        timeout=10,
    )


def test_estimate(angle_service, session):
    crop = synthetic_crop(62.0)
    frame = np.full((224, 224, 3), (120, 125, 118), np.uint8)
    frame[80:130, 100:150] = crop  # the object in a frame; the detector's box around it
    rep = call_retry(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=Image.from_array(frame), box=[103.0, 92, 147, 118], want_crop=True),
        AngleReply,
        timeout=10,
    )
    assert rep.crop is not None and (rep.crop.width, rep.crop.height) == (50, 50)
    assert abs((rep.angle_deg - 62.0 + 90) % 180 - 90) < 5 and rep.model.startswith("angle-rgb-")
    rep = _estimate(session, binarize(crop), "binary")
    assert abs((rep.angle_deg - 62.0 + 90) % 180 - 90) < 5 and rep.model.startswith("angle-binary-")


def _raw_request(image_fields, input_kind="rgb", box=(10.0, 10.0, 40.0, 40.0)):
    return encode(AngleRequest(image=Image(**image_fields), box=list(box), input=input_kind))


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
            "takes rgb8 or jpeg images, got mono8",
        ),
        (
            _raw_request({"width": 50, "height": 50, "data": CROP.tobytes()}, box=(60, 5, 70, 9)),
            ErrorCode.BAD_REQUEST,
            "lies outside the 50x50 image",
        ),
        (
            _raw_request({"width": 50, "height": 50, "data": CROP.tobytes()}, box=(9, 9, 12, 12)),
            ErrorCode.BAD_REQUEST,
            "under 8 px a side",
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


def _reload(session, data: bytes, kind="rgb"):
    req = ReloadRequest(checkpoint=data, input=kind)
    return call(session, keys.ANGLE_RELOAD, req, ReloadReply, timeout=10)


def test_reload(angle_service, session, make_ckpt):
    """Checkpoint bytes travel in the request (no shared disk): garbage is refused and the
    old model keeps serving; good bytes swap in, the reply names both models and the bytes'
    SHA-256; too many bytes are refused by the caller before anything is sent."""
    before = _estimate(session, CROP).model
    for garbage in (b"PK\x03\x04 half a zip", b"\x80\x02not a checkpoint"):
        with pytest.raises(BusError) as err:
            _reload(session, garbage)
        assert err.value.code == ErrorCode.BAD_REQUEST
        assert "refused checkpoint" in err.value.message
        assert f"still serving {before}" in err.value.message
        assert _estimate(session, CROP).model == before
    with pytest.raises(BusError) as err:  # within the payload limit: the service refuses it
        _reload(session, bytes(MAX_CHECKPOINT + 1))
    assert err.value.code == ErrorCode.BAD_REQUEST
    assert f"over the {MAX_CHECKPOINT}-byte limit" in err.value.message
    with pytest.raises(BusError) as err:  # over it: the caller refuses to send it
        _reload(session, bytes(MAX_CHECKPOINT + 64 * 1024))
    assert err.value.code == ErrorCode.PAYLOAD_TOO_LARGE
    assert "(refused before sending)" in err.value.message
    assert _estimate(session, CROP).model == before

    good = make_ckpt("rgb", name="fresh.pt", seed=7).read_bytes()
    rep = _reload(session, good)
    assert rep.previous == before and rep.model != before and rep.input == "rgb"
    assert rep.sha256 == hashlib.sha256(good).hexdigest()
    assert _estimate(session, CROP).model == rep.model
    # the binary model was not touched
    assert _estimate(session, binarize(CROP), "binary").model.startswith("angle-binary-")
    # put the shipped one back for other tests in this session
    from grasp_angle.model import DEFAULT_WEIGHTS

    back = _reload(session, DEFAULT_WEIGHTS["rgb"].read_bytes())
    assert back.model == before
    assert np.isfinite(_estimate(session, CROP).angle_deg)


def test_every_reload_is_audited_with_its_sha256_and_caller(angle_service, session, make_ckpt):
    import time

    from grasp_angle.model import DEFAULT_WEIGHTS

    t0 = time.time()
    good = make_ckpt("rgb", name="audited.pt", seed=8).read_bytes()
    req = ReloadRequest(checkpoint=good, input="rgb", caller="audit test")
    rep = call(session, keys.ANGLE_RELOAD, req, ReloadReply, timeout=10)
    with pytest.raises(BusError):
        call(session, keys.ANGLE_RELOAD, ReloadRequest(checkpoint=b"junk"), ReloadReply)
    _reload(session, DEFAULT_WEIGHTS["rgb"].read_bytes())  # the shipped one back
    entries = call(session, keys.ANGLE_AUDIT, AuditRequest(since=t0), AuditReply).entries
    assert [e.action for e in entries] == ["reload"] * 3
    ok, junk, back = entries
    assert ok.detail == f"rgb model, {len(good)} bytes, sha256 {rep.sha256}"
    assert ok.caller == ["audit test"] and ok.outcome == "ok" and ok.service == "angle"
    assert ok.session == str(session.zid())
    assert junk.outcome.startswith("bad_request: refused checkpoint") and junk.caller == []
    assert back.outcome == "ok"
