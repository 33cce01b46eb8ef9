import os

import numpy as np
import pytest
import torch

from grasp_angle.bench import synthetic_crop
from grasp_angle.model import (
    DEFAULT_WEIGHTS,
    FORMAT,
    AngleNet,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from grasp_angle.presets import predict, to_input
from grasp_robotics.crops import angle_error_deg


def test_roundtrip_keeps_predictions(make_ckpt):
    path = make_ckpt("rgb", args={"lr": 1.0}, epoch=3, metrics={"mae": 0.5})
    m = load_checkpoint(path, expect_input="rgb")
    assert m.input == "rgb" and m.model_id.startswith("angle-rgb-")
    assert m.meta["epoch"] == 3 and m.meta["args"] == {"lr": 1.0}
    assert os.path.getsize(path) < 2_000_000
    x = np.stack([synthetic_crop(a) for a in (10.0, 70.0)])
    assert predict(m.net, x).shape == (2,)


def _nan_checkpoint(path):
    net = AngleNet(3)
    with torch.no_grad():
        net.head[-1].weight.fill_(float("nan"))
    save_checkpoint(path, net, "rgb", "angle-rgb-nan", half=False)


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda p: p.write_bytes(b"not a checkpoint at all"), "not a readable checkpoint"),
        (lambda p: torch.save({"format": "other/9"}, p), "format 'other/9'"),
        (lambda p: torch.save([1, 2, 3], p), "format 'list'"),
        (_nan_checkpoint, "NaN or infinity"),
        (lambda p: None, "no such file"),
    ],
)
def test_broken_checkpoints_are_refused(tmp_path, make, match):
    path = tmp_path / "broken.pt"
    make(path)
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(path)


def test_truncated_and_mismatched_checkpoints_are_refused(make_ckpt, tmp_path):
    good = make_ckpt("binary")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(cut)
    with pytest.raises(CheckpointError, match="a binary model, expected a rgb model"):
        load_checkpoint(good, expect_input="rgb")
    ckpt = torch.load(good, weights_only=True)
    ckpt["state_dict"].pop("head.1.weight")
    torch.save(ckpt, tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="do not fit the network"):
        load_checkpoint(tmp_path / "missing.pt")
    assert ckpt["format"] == FORMAT


@pytest.mark.parametrize("kind", ["rgb", "binary"])
def test_shipped_checkpoints(kind):
    path = DEFAULT_WEIGHTS[kind]
    assert path.stat().st_size < 2_000_000
    m = load_checkpoint(path, expect_input=kind)
    assert m.meta["args"]["input"] == kind and m.meta["epoch"] > 0 and m.meta["metrics"]
    angles = np.arange(5.0, 180.0, 20.0)
    x = np.stack([to_input(synthetic_crop(a), kind) for a in angles])
    err = angle_error_deg(predict(m.net, x), angles)
    assert np.abs(err).max() < 5.0, err
