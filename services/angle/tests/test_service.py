"""The estimator without a bus: it cuts its own crop, checks its input, reloads from bytes."""

import hashlib

import numpy as np
import pytest

from grasp_angle.bench import synthetic_crop
from grasp_angle.model import load_checkpoint
from grasp_angle.service import AngleEstimator, whole_image_box
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import AngleRequest, Image, ReloadRequest
from grasp_robotics.crops import binarize, square_crop


@pytest.fixture
def est(make_ckpt):
    return AngleEstimator(
        {k: load_checkpoint(make_ckpt(k), expect_input=k) for k in ("rgb", "binary")}, tta="none"
    )


def _frame(angle=40.0, at=(60, 100), side=50, size=224):
    """A frame with a synthetic parallelepiped crop pasted at ``at`` (x, y); its box."""
    frame = np.full((size, size, 3), (120, 125, 118), np.uint8)
    x, y = at
    frame[y : y + side, x : x + side] = synthetic_crop(angle, size=side)
    return frame, [x + 5.0, y + 14.0, x + side - 5.0, y + side - 14.0]


def test_the_service_cuts_the_papers_crop_from_the_frame_and_box(est):
    """The crop the network reads (want_crop) is grasp_robotics.crops.square_crop of the
    frame at the box, 50x50, as every caller used to cut it; binary is its binarization."""
    frame, box = _frame()
    rep = est.estimate(AngleRequest(image=Image.from_array(frame), box=box, want_crop=True))
    assert 0 <= rep.angle_deg < 180 and rep.model.startswith("angle-rgb-")
    assert (rep.crop.width, rep.crop.height, rep.crop.encoding) == (50, 50, "rgb8")
    crop = np.frombuffer(rep.crop.data, np.uint8).reshape(50, 50, 3)
    np.testing.assert_array_equal(crop, square_crop(frame, box))
    b = est.estimate(
        AngleRequest(image=Image.from_array(frame), box=box, input="binary", want_crop=True)
    )
    assert b.crop.encoding == "mono8" and b.model.startswith("angle-binary-")
    mask = np.frombuffer(b.crop.data, np.uint8).reshape(50, 50)
    np.testing.assert_array_equal(mask, binarize(square_crop(frame, box)))
    # the crop is only sent back when asked for
    assert est.estimate(AngleRequest(image=Image.from_array(frame), box=box)).crop is None


def test_a_crop_sent_whole_reads_as_itself(est):
    """Data that are crops already (the angle datasets) go whole: whole_image_box's crop is
    the image itself, for colour crops and for masks of any square size."""
    for side in (50, 120):
        crop = synthetic_crop(40.0, size=side)
        box = whole_image_box(side, side)
        assert square_crop(crop, box, size=side).tolist() == crop.tolist()
        for img, kind in ((crop, "rgb"), (binarize(crop), "binary")):
            rep = est.estimate(AngleRequest(image=Image.from_array(img), box=box, input=kind))
            assert 0 <= rep.angle_deg < 180 and rep.model.startswith(f"angle-{kind}-")


@pytest.mark.parametrize(
    "img,box,kind,match",
    [
        (np.zeros((50, 50), np.uint8), None, "rgb", "takes rgb8 or jpeg images, got mono8"),
        (np.zeros((224, 224, 3), np.uint8), [10, 10, 14, 15], "rgb", "under 8 px a side"),
        (np.zeros((50, 50), np.uint8), None, "binary", "no object pixels"),
    ],
)
def test_bad_requests_say_what_is_wrong(est, img, box, kind, match):
    box = box or whole_image_box(img.shape[1], img.shape[0])
    with pytest.raises(BusError, match=match) as err:
        est.estimate(AngleRequest(image=Image.from_array(img), box=box, input=kind))
    assert err.value.code == ErrorCode.BAD_REQUEST


@pytest.mark.parametrize(
    "box,match",
    [
        ([10, 10, 40], "box needs 4 values"),
        ([40, 10, 10, 40], r"needs x1 < x2 and y1 < y2"),
        ([230, 10, 260, 40], "lies outside the 224x224 image"),
        ([10, float("nan"), 40, 40], "box contains NaN or infinity"),
    ],
)
def test_a_bad_box_is_refused_by_the_contract(box, match):
    """The contract's check_box, run on every decoded request before the estimator."""
    req = AngleRequest(image=Image.from_array(np.zeros((224, 224, 3), np.uint8)), box=box)
    with pytest.raises(BusError, match=match) as err:
        req.validate()
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_reload_from_bytes_refuses_broken_and_keeps_old(est, make_ckpt):
    old = est.model("rgb").model_id
    frame, box = _frame(5.0)
    wrong_kind = make_ckpt("binary", name="b.pt").read_bytes()
    for data in (b"\x00" * 100, b"PK\x03\x04 half a zip", wrong_kind):
        with pytest.raises(BusError, match=f"refused checkpoint.*still serving {old}") as err:
            est.reload(ReloadRequest(checkpoint=data, input="rgb"))
        assert err.value.code == ErrorCode.BAD_REQUEST
        assert est.model("rgb").model_id == old
    assert "a binary model, expected a rgb model" in str(err.value.message)
    new = make_ckpt("rgb", name="new.pt", seed=1).read_bytes()
    rep = est.reload(ReloadRequest(checkpoint=new, input="rgb"))
    assert rep.previous == old and rep.model != old and est.model("rgb").model_id == rep.model
    assert rep.sha256 == hashlib.sha256(new).hexdigest()
    assert est.estimate(AngleRequest(image=Image.from_array(frame), box=box)).model == rep.model


def test_jpeg_frames(est):
    import cv2

    frame, box = _frame(25.0)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    assert ok
    good = Image(width=224, height=224, encoding="jpeg", data=buf.tobytes())
    assert 0 <= est.estimate(AngleRequest(image=good, box=box)).angle_deg < 180
    lying = Image(width=200, height=200, encoding="jpeg", data=buf.tobytes())
    with pytest.raises(BusError, match="JPEG header says 224x224 but the image says 200x200"):
        est.estimate(AngleRequest(image=lying, box=box))
