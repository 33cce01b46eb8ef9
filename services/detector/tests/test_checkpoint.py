"""The shipped checkpoint: small, carries its recipe, finds the three objects in a seeded scene."""

import numpy as np
import pytest

from grasp_detector.boxes import iou
from grasp_detector.detect import FasterRCNNDetector, make_detector
from grasp_detector.metrics import match
from grasp_detector.model import CLASSES, DEFAULT_WEIGHTS, WEIGHTS_DIR


@pytest.fixture(scope="module")
def detector():
    import torch

    torch.set_num_threads(1)
    return FasterRCNNDetector(DEFAULT_WEIGHTS)


@pytest.fixture(scope="module")
def served():
    """The detector the service runs by default: the shipped Faster R-CNN + crop verifier."""
    import torch

    torch.set_num_threads(1)
    det = make_detector("faster-rcnn")
    assert det.verifier is not None and det.model_id.endswith(det.verifier.model_id)
    return det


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


def test_ignores_unknown_objects(render_scene, served):
    """Scenes with distractors, the served detector: nothing reported on an unknown object,
    no other false positive, and none of the three objects missed (each counted on its own,
    so a false positive can never make up for a miss)."""
    on_unknown, other_fp, missed = [], [], []
    for seed in (21, 22, 23, 24):
        rgb, truth, unknown = render_scene(seed, distractors=2, unknown=True)
        assert set(truth) == set(CLASSES) and len(unknown) == 2, (seed, truth, unknown)
        dets = served.detect(rgb)
        gt_labels = np.array([CLASSES.index(n) + 1 for n in truth])
        pairs, unmatched_gt, unmatched_det = match(
            np.array(list(truth.values())),
            gt_labels,
            np.array([d.box for d in dets], float).reshape(-1, 4),
            np.array([CLASSES.index(d.label) + 1 for d in dets]),
            np.array([d.score for d in dets]),
            same_class=True,
        )
        missed += [(seed, list(truth)[g]) for g in unmatched_gt]
        for d in unmatched_det:
            best = iou(np.array([dets[d].box]), unknown).max()
            (on_unknown if best >= 0.3 else other_fp).append((seed, dets[d], round(best, 2)))
    assert not on_unknown, f"detections on unknown objects: {on_unknown}"
    assert not other_fp, f"false positives elsewhere: {other_fp}"
    assert not missed, f"objects missed: {missed}"
