"""The shipped checkpoint: small, carries its recipe, finds the three objects in a seeded scene."""

import numpy as np
import pytest

from grasp_detector.detect import FasterRCNNDetector
from grasp_detector.evaluate import iou
from grasp_detector.model import DEFAULT_WEIGHTS, WEIGHTS_DIR


@pytest.fixture(scope="module")
def detector():
    import torch

    torch.set_num_threads(1)
    return FasterRCNNDetector(DEFAULT_WEIGHTS)


def test_checkpoint_is_small_and_documented(detector):
    assert DEFAULT_WEIGHTS.stat().st_size < 20e6
    meta = detector.meta
    assert meta["args"]["command"].startswith("python -m grasp_detector.train")
    assert meta["epoch"] >= 1 and "val" in meta["metrics"]
    assert detector.model_id.startswith("faster-rcnn-compact-")
    assert detector.model_id in (WEIGHTS_DIR / "MODEL_CARD.md").read_text()


@pytest.mark.parametrize("seed", [7, 8, 9])
def test_finds_the_three_objects_in_a_seeded_scene(render_scene, detector, seed):
    rgb, truth = render_scene(seed)
    assert set(truth) == {"cylinder", "parallelepiped", "toroid"}
    dets = detector.detect(rgb)
    assert sorted(d.label for d in dets) == sorted(truth), dets
    for d in dets:
        assert d.score >= 0.5
        assert iou(np.array([d.box]), truth[d.label][None])[0, 0] > 0.8, (d, truth[d.label])


def test_ignores_unknown_objects(render_scene, detector):
    """Scenes with distractors: only the three classes are reported."""
    extra = 0
    for seed in (21, 22, 23, 24):
        rgb, truth = render_scene(seed, distractors=2)
        dets = detector.detect(rgb)
        extra += len(dets) - len(truth)
    assert extra <= 0
