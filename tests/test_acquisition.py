"""The paper's Acquisition over a real stack: acquire crops, fine-tune the served angle network.

`grasp retrain-angle` fetches the served checkpoint over the bus, fine-tunes it, scores both
on the acquired held-out crops, and hot-reloads only a model that is no worse; the reply (or
the error) gives both figures. A ruined fine-tune is refused and the old model keeps serving.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from stacks import LocalStack

from grasp_bus import keys
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    Image,
    ReloadReply,
    ReloadRequest,
    WeightsReply,
    WeightsRequest,
)
from grasp_runtime.client import call


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("acq"))
    yield s
    s.close()


@pytest.fixture(scope="module")
def acquired(stack, tmp_path_factory):
    out = tmp_path_factory.mktemp("acquired")
    p = stack.cli("acquire", "--n", "40", "--test", "20", "--seed", "61000", "--out", str(out))
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    res = json.loads(stdout)
    assert res["crops"] == 40 and res["test"] == 20
    return out


def test_acquisition_stores_the_crops_the_angle_service_cut(acquired):
    """The dataset holds what the network read: grasp-angle's own 50x50 crops (want_crop)."""
    labels = json.loads((acquired / "labels.json").read_text())
    first = labels["crops"][0]["file"]
    rgb = cv2.imread(str(acquired / "rgb" / first))
    binary = cv2.imread(str(acquired / "binary" / first), cv2.IMREAD_GRAYSCALE)
    assert rgb.shape == (50, 50, 3) and binary.shape == (50, 50)
    assert set(np.unique(binary)) <= {0, 255} and rgb.std() > 5  # a crop, not a blank


def _served(stack) -> str:
    img = Image.from_array(np.full((224, 224, 3), 128, np.uint8))
    req = AngleRequest(image=img, box=[90.0, 90.0, 130.0, 120.0])
    return call(stack.session, keys.ANGLE_ESTIMATE, req, AngleReply, 10).model


def test_the_served_checkpoint_comes_over_the_bus(stack):
    rep = call(stack.session, keys.ANGLE_WEIGHTS, WeightsRequest(input="rgb"), WeightsReply, 10)
    assert rep.model == _served(stack) and rep.input == "rgb"
    assert len(rep.checkpoint) > 100_000  # the whole checkpoint, not a path


def test_a_ruined_fine_tune_is_refused_and_the_old_model_keeps_serving(stack, acquired, tmp_path):
    before = _served(stack)
    p = stack.cli(
        "retrain-angle", "--data", str(acquired), "--epochs", "2", "--lr", "5",
        "--out", str(tmp_path / "run"),
    )  # fmt: skip
    _, stderr = p.communicate(timeout=300)
    assert p.returncode == 1, stderr
    assert "not reloaded" in stderr and f"against the served {before}" in stderr
    assert "on the same 20 held-out crops" in stderr
    assert _served(stack) == before


def _serve_a_weak_model(stack, acquired, tmp_path) -> str:
    """Train an angle network 10 epochs from scratch on the 20 acquired train crops; serve it.

    Why: the shipped model is within about 0.3 deg on acquired crops, and whether 8 epochs on
    20 of them beat it by a hair or lose by one depended on which boxes the detector drew
    (a verifier ensemble's crops turned 0.42 < 0.43 deg into 0.45 > 0.39). From a weak served
    model (about 20 deg) 30 fine-tune epochs reach about 6 deg, so this test checks the
    mechanism (fine-tune the served weights, accept, hot-reload) and does not pass or fail by
    a hair. The issue's bar, 300 crops against the shipped model, is measured by the command
    in the angle model card.
    """
    weak = tmp_path / "weak_rgb.pt"
    p = subprocess.run(
        [sys.executable, "-m", "grasp_angle.train", "--input", "rgb", "--epochs", "10",
         "--data", str(acquired), "--out", str(tmp_path / "weak"), "--export", str(weak),
         "--no-progress"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    req = ReloadRequest(checkpoint=weak.read_bytes())  # bytes: no disk shared with the service
    rep = call(stack.session, keys.ANGLE_RELOAD, req, ReloadReply, 30)
    assert rep.sha256 == hashlib.sha256(weak.read_bytes()).hexdigest()
    assert _served(stack) == rep.model
    return rep.model


def test_fine_tuning_on_acquired_crops_is_accepted_and_served(stack, acquired, tmp_path):
    """30 epochs from the served (weak) weights on 20 train crops: better on the 20 held out."""
    before = _serve_a_weak_model(stack, acquired, tmp_path)
    p = stack.cli(
        "retrain-angle", "--data", str(acquired), "--epochs", "30", "--out", str(tmp_path / "run"),
    )  # fmt: skip
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    res = json.loads(stdout)
    assert res["mode"] == "fine-tuned" and res["held_out_crops"] == 20
    assert res["val_mae_deg"] < res["served_val_mae_deg"]
    assert res["previous"] == before and _served(stack) == res["model"] != before
    assert res["metrics"]["baseline_model"] == before
    assert res["sha256"] == hashlib.sha256(Path(res["weights"]).read_bytes()).hexdigest()
