"""The shipped checkpoint: small, carries its recipe, finds the three objects in a seeded scene."""

import numpy as np
import pytest
import torch

from grasp_detector.boxes import iou
from grasp_detector.detect import FasterRCNNDetector, make_detector
from grasp_detector.model import CLASSES, DEFAULT_WEIGHTS, WEIGHTS_DIR
from grasp_detector_train.metrics import match


@pytest.fixture(scope="module")
def detector():
    import torch

    torch.set_num_threads(1)
    return FasterRCNNDetector(DEFAULT_WEIGHTS, tta="none")  # the checkpoint alone, one view


@pytest.fixture(scope="module")
def served():
    """The detector the service runs by default: the shipped Faster R-CNN + crop verifier."""
    import torch

    torch.set_num_threads(1)
    det = make_detector("faster-rcnn")
    assert det.verifier is not None and det.verifier.views == 4
    assert det.model_id.endswith(f"+{det.verifier.model_id}+flips")  # the default test-time views
    return det


def test_checkpoint_is_small_and_documented(detector):
    assert DEFAULT_WEIGHTS.stat().st_size < 20e6
    meta = detector.meta
    # the served checkpoint was trained before training moved to grasp_detector_train
    trainers = ("python -m grasp_detector.train ", "python -m grasp_detector_train.train ")
    assert meta["args"]["command"].startswith(trainers)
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


def test_ignores_unknown_objects(render_scene, served, observation_camera):
    """Scenes with distractors, the served detector: nothing reported on an unknown object,
    no other false positive, and none of the three objects missed (each counted on its own,
    so a false positive can never make up for a miss)."""
    on_unknown, other_fp, missed = [], [], []
    for seed in (21, 22, 23, 24):
        rgb, truth, unknown = render_scene(seed, distractors=2, unknown=True)
        assert set(truth) == set(CLASSES) and len(unknown) == 2, (seed, truth, unknown)
        dets = served.detect(rgb, camera=observation_camera)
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


def test_flipped_views_map_back_to_the_frame():
    from grasp_detector.detect import class_nms, flipped_views, merge_flipped

    rgb = np.zeros((224, 224, 3), np.uint8)
    rgb[20:40, 10:30] = 255
    views = flipped_views(rgb)
    assert views[1][20:40, 194:214].min() == 255 and views[2][184:204, 10:30].min() == 255
    box = np.array([[10, 20, 30, 40]], np.float32)
    outs = [
        {"boxes": box, "labels": np.array([1]), "scores": np.array([0.9], np.float32)},
        {"boxes": np.array([[194, 20, 214, 40]], np.float32), "labels": np.array([1]),
         "scores": np.array([0.8], np.float32)},
        {"boxes": np.array([[10, 184, 30, 204]], np.float32), "labels": np.array([2]),
         "scores": np.array([0.7], np.float32)},
    ]  # fmt: skip
    merged = merge_flipped(outs, 224, 224)
    assert np.allclose(merged["boxes"], np.repeat(box, 3, 0))  # the same place, three times
    out = class_nms(merged)  # without a verifier: per class, the best box of each class stays
    assert list(out["labels"]) == [1, 2] and np.allclose(out["scores"], [0.9, 0.7])


def test_test_time_views_are_a_choice(served, observation_camera):
    rgb = np.zeros((224, 224, 3), np.uint8)
    one = make_detector("faster-rcnn", tta="none")
    assert one.verifier.views == 1 and not one.model_id.endswith("+flips")
    assert served.model_id == one.model_id + "+flips"
    assert isinstance(one.detect(rgb, camera=observation_camera), list)
    assert isinstance(served.detect(rgb, camera=observation_camera), list)
    with pytest.raises(ValueError, match="unknown test-time augmentation 'mirror'"):
        make_detector("faster-rcnn", tta="mirror")


def test_flips_find_the_three_objects_in_a_seeded_scene(render_scene, served, observation_camera):
    rgb, truth = render_scene(7)
    dets = served.detect(rgb, camera=observation_camera)
    assert sorted(d.label for d in dets) == sorted(truth), dets
    for d in dets:
        assert iou(np.array([d.box]), truth[d.label][None])[0, 0] > 0.8, (d, truth[d.label])


def test_a_one_view_twin_shares_the_networks_and_the_lock(served, observation_camera):
    twin = served.with_tta("none")
    assert twin.model is served.model and twin._lock is served._lock
    members = getattr(served.verifier, "members", (served.verifier,))  # one, or an ensemble
    twins = getattr(twin.verifier, "members", (twin.verifier,))
    assert all(t.net is m.net for t, m in zip(twins, members, strict=True))
    assert twin.verifier.views == 1 and all(t.views == 1 for t in twins)
    assert served.verifier.views == 4 and served.model_id.endswith("+flips")  # unchanged
    assert twin.model_id == served.model_id.removesuffix("+flips")
    rgb = np.zeros((224, 224, 3), np.uint8)
    assert twin.raw(rgb, camera=observation_camera)["boxes"].shape[1] == 4
    assert twin.verification(observation_camera) == "metric"


def test_without_a_camera_the_faster_rcnn_answers_alone(render_scene, served, observation_camera):
    """No camera, no metric crops: the Faster R-CNN's own boxes (its per-class NMS), and the
    detector says so; with the camera the verifier rescores them."""
    from grasp_detector.detect import class_nms

    rgb, truth = render_scene(7)
    assert served.verification(None) == "no_camera"
    alone = served.raw(rgb)
    with served._lock, torch.inference_mode():
        want = class_nms(served.network_output(rgb))
    np.testing.assert_allclose(alone["scores"], want["scores"])
    assert sorted(d.label for d in served.detect(rgb)) == sorted(truth)
    verified = served.raw(rgb, camera=observation_camera)
    assert not np.array_equal(verified["scores"], alone["scores"])
