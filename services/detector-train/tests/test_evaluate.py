"""Matching rules of the evaluation: hits, misses, false positives, truncated ignore regions."""

import numpy as np
import pytest

from grasp_detector_train.evaluate import OtherSetError, generate
from grasp_detector_train.metrics import (
    coco_with_ignore,
    confusion,
    false_positives,
    match_ignoring,
)


class _Data:
    """The fields of engine.DetectionSet that the metrics read."""

    def __init__(self, boxes, labels, truncation, anns=()):
        self.boxes = [np.array(b, float).reshape(-1, 4) for b in boxes]
        self.labels = [np.array(lab, int) for lab in labels]
        self.truncation = [np.array(t, float) for t in truncation]
        self.coco = {"annotations": list(anns)}


def _pred(boxes, labels, scores):
    return {
        "boxes": np.array(boxes, float).reshape(-1, 4),
        "labels": np.array(labels, int),
        "scores": np.array(scores, float),
    }


def test_detection_on_an_ignored_object_is_neither_hit_nor_false_positive():
    gt = np.array([[10, 10, 40, 40], [0, 100, 8, 130]], float)  # the second: a border sliver
    ignore = np.array([False, True])
    dets = np.array([[11, 10, 40, 41], [0, 98, 10, 131], [150, 150, 180, 180]], float)
    pairs, ugt, udet = match_ignoring(
        gt, np.array([1, 2]), ignore, dets, np.array([1, 2, 1]), np.array([0.9, 0.8, 0.7])
    )
    assert pairs == [(0, 0)]
    assert ugt == []  # the ignored sliver is not a miss
    assert udet == [2]  # only the detection on empty table is a false positive


def test_confusion_counts_ignored_objects_only_in_the_strict_matrix():
    data = _Data([[[10, 10, 40, 40], [0, 100, 8, 130]]], [[1, 3]], [[0.0, 0.8]])
    preds = [_pred([[10, 10, 40, 40]], [2], [0.9])]  # right place, wrong class
    cm = confusion(data, preds, 0.5)
    assert cm[1, 2] == 1 and cm.sum() == 1  # the sliver is not counted
    strict = confusion(data, preds, 0.5, None)
    assert strict[3, 0] == 1 and strict.sum() == 2  # strictly, the sliver is a miss
    assert false_positives(data, preds, 0.5) == 1  # wrong class: no object of its class there
    assert false_positives(data, [_pred([], [], [])], 0.5) == 0


def test_threshold_and_ignore_in_the_coco_ground_truth():
    anns = [{"id": 1, "truncation": 0.7, "iscrowd": 0}, {"id": 2, "truncation": 0.1, "iscrowd": 0}]
    data = _Data([[]], [[]], [[]], anns)
    gt, n = coco_with_ignore(data, 0.5)
    assert n == 1 and [a["iscrowd"] for a in gt["annotations"]] == [1, 0]
    assert data.coco["annotations"][0]["iscrowd"] == 0  # the dataset itself is not changed
    assert coco_with_ignore(data, None) == (data.coco, 0)


def test_kept_sets_are_reused_and_another_set_is_refused(tmp_path):
    """``--sets``: a folder holding the same set is not rendered again; another one is refused."""
    out = generate(2, 4242, tmp_path / "test", 0.3)
    stamp = (out / "test.json").stat().st_mtime_ns
    assert generate(2, 4242, tmp_path / "test", 0.3) == out
    assert (out / "test.json").stat().st_mtime_ns == stamp  # reused, not rendered again
    with pytest.raises(OtherSetError, match="seed 4242 \\(wanted 4243\\)"):
        generate(2, 4243, tmp_path / "test", 0.3)
    with pytest.raises(OtherSetError, match="hard cases none \\(wanted discs\\)"):
        generate(2, 4242, tmp_path / "test", 0.3, "discs")
