"""The estimator without a bus: input checks and reload semantics."""

import numpy as np
import pytest

from grasp_angle.bench import synthetic_crop
from grasp_angle.model import load_checkpoint
from grasp_angle.service import AngleEstimator
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import AngleRequest, Image, ReloadRequest
from grasp_robotics.crops import binarize


@pytest.fixture
def est(make_ckpt):
    return AngleEstimator(
        {k: load_checkpoint(make_ckpt(k), expect_input=k) for k in ("rgb", "binary")}, tta="none"
    )


def test_estimate_both_kinds_and_any_square_size(est):
    rgb = synthetic_crop(40.0, size=120)
    for img, kind in ((rgb, "rgb"), (binarize(rgb), "binary")):
        rep = est.estimate(AngleRequest(image=Image.from_array(img), input=kind))
        assert 0 <= rep.angle_deg < 180 and rep.model.startswith(f"angle-{kind}-")


@pytest.mark.parametrize(
    "img,kind,match",
    [
        (binarize(synthetic_crop(10.0)), "rgb", "takes rgb8 or jpeg crops, got mono8"),
        (synthetic_crop(10.0), "binary", "takes mono8 crops, got rgb8"),
        (np.zeros((8, 8, 3), np.uint8), "rgb", "outside 16..512"),
        (np.zeros((50, 80, 3), np.uint8), "rgb", "not square"),
        (np.zeros((50, 50), np.uint8), "binary", "no object pixels"),
    ],
)
def test_bad_crops(est, img, kind, match):
    with pytest.raises(BusError, match=match) as err:
        est.estimate(AngleRequest(image=Image.from_array(img), input=kind))
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_reload_refuses_broken_and_keeps_old(est, make_ckpt, tmp_path):
    old = est.model("rgb").model_id
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"\x00" * 100)
    for path, kind in ((broken, "rgb"), (make_ckpt("binary", name="b.pt"), "rgb")):
        with pytest.raises(BusError, match=f"refused checkpoint.*still serving {old}"):
            est.reload(ReloadRequest(path=str(path), input=kind))
        assert est.model("rgb").model_id == old
    new = make_ckpt("rgb", name="new.pt", seed=1)
    rep = est.reload(ReloadRequest(path=str(new), input="rgb"))
    assert rep.previous == old and rep.model != old and est.model("rgb").model_id == rep.model
    crop = Image.from_array(synthetic_crop(5.0))
    assert est.estimate(AngleRequest(image=crop)).model == rep.model


def test_jpeg_crops(est):
    import cv2

    crop = synthetic_crop(25.0, size=60)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    assert ok
    good = Image(width=60, height=60, encoding="jpeg", data=buf.tobytes())
    assert 0 <= est.estimate(AngleRequest(image=good)).angle_deg < 180
    lying = Image(width=50, height=50, encoding="jpeg", data=buf.tobytes())
    with pytest.raises(BusError, match="JPEG header says 60x60 but the image says 50x50"):
        est.estimate(AngleRequest(image=lying))
