"""The evaluation's metrics: matching, confusion matrix, false positives, COCO AP.

Classification is per object instance, background included, as in the paper's confusion
matrix: detections (score >= threshold) are matched greedily by score to the unmatched
ground-truth object of highest IoU >= 0.5; an unmatched object counts as predicted
background, an unmatched detection as a background object predicted as its class.

Objects the frame cuts by more than half (``truncation`` > TRUNCATION_IGNORE, from the
dataset's wide-view render; KITTI's hardest level stops at the same 50 %) are ignore regions,
as COCO treats crowds: a detection on one is neither a hit nor a false positive, and missing
one is not a miss. The strict figures over every annotated object are reported as well
(``*_all_objects``). Unknown distractor objects are never ignored: any detection on one is a
false positive, however little of it is in view.

``data`` arguments are engine.DetectionSet (or anything with its boxes, labels, truncation
and coco fields).
"""

from __future__ import annotations

import time

import numpy as np

from grasp_bus.messages import CameraModel
from grasp_detector.boxes import ioa, iou
from grasp_detector.detect import Detector
from grasp_detector.model import CLASSES
from grasp_detector_train.engine import coco_detections, coco_evaluate

LABELS = ("background", *CLASSES)  # rows and columns of the confusion matrix
TRUNCATION_IGNORE = 0.5  # objects more than half outside the frame are ignore regions


def match(
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    boxes: np.ndarray,
    labels: np.ndarray,
    scores: np.ndarray,
    same_class: bool = False,
    thr: float = 0.5,
) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """Greedy matching by score: (gt index, detection index) pairs, unmatched gt, unmatched det."""
    order = np.argsort(-np.asarray(scores))
    ious = iou(boxes, gt_boxes) if len(gt_boxes) and len(boxes) else np.zeros((len(boxes), 0))
    taken: set[int] = set()
    pairs, unmatched_det = [], []
    for d in order:
        best, best_iou = -1, thr
        for g in range(len(gt_boxes)):
            if g in taken or (same_class and gt_labels[g] != labels[d]):
                continue
            if ious[d, g] >= best_iou:
                best, best_iou = g, ious[d, g]
        if best >= 0:
            taken.add(best)
            pairs.append((best, int(d)))
        else:
            unmatched_det.append(int(d))
    unmatched_gt = [g for g in range(len(gt_boxes)) if g not in taken]
    return pairs, unmatched_gt, unmatched_det


def ignored(data, i: int, truncation_ignore: float | None) -> np.ndarray:
    """Boolean per ground-truth box of image ``i``: is it an ignore region?"""
    n = len(data.boxes[i])
    if truncation_ignore is None or data.truncation is None:
        return np.zeros(n, bool)
    return np.asarray(data.truncation[i]) > truncation_ignore


def match_ignoring(
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    ignore: np.ndarray,
    boxes: np.ndarray,
    labels: np.ndarray,
    scores: np.ndarray,
    same_class: bool = False,
) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """match() on the counted objects, then drop detections lying on an ignore region.

    A detection lies on one when half of it is inside (COCO's rule for crowds). Indices
    refer to the full gt arrays.
    """
    keep = np.flatnonzero(~ignore)
    pairs, ugt, udet = match(gt_boxes[keep], gt_labels[keep], boxes, labels, scores, same_class)
    pairs = [(int(keep[g]), d) for g, d in pairs]
    ugt = [int(keep[g]) for g in ugt]
    ign = np.asarray(gt_boxes).reshape(-1, 4)[ignore]
    if len(ign) and udet:
        inside = ioa(np.asarray(boxes).reshape(-1, 4)[udet], ign).max(axis=1)
        udet = [d for d, r in zip(udet, inside, strict=True) if r < 0.5]
    return pairs, ugt, udet


def coco_with_ignore(data, truncation_ignore: float | None) -> tuple[dict, int]:
    """The COCO ground truth with truncated objects marked iscrowd (pycocotools ignores them)."""
    if truncation_ignore is None:
        return data.coco, 0
    anns, n = [], 0
    for a in data.coco["annotations"]:
        if a.get("truncation", 0.0) > truncation_ignore:
            a = a | {"iscrowd": 1}
            n += 1
        anns.append(a)
    return data.coco | {"annotations": anns}, n


def cameras(data) -> list[CameraModel | None]:
    """Each image's camera from its record (grasp_sim.camera.record_camera; None if unknown)."""
    from grasp_sim.camera import record_camera

    return [record_camera(r) for r in data.records]


def run_detector(
    detector: Detector, images: list[np.ndarray], cams: list[CameraModel | None] | None = None
) -> tuple[list[dict], list[float]]:
    """All detections (no threshold) of every image as arrays, and per-image latency in ms.

    ``cams``: each image's camera (cameras), for a metric verifier.
    """
    out, ms = [], []
    cams = cams if cams is not None else [None] * len(images)
    for im, cam in zip(images, cams, strict=True):
        t = time.perf_counter()
        dets = detector.detect(im, score_threshold=0.0, camera=cam)
        ms.append((time.perf_counter() - t) * 1000)
        out.append(
            {
                "boxes": np.array([d.box for d in dets], float).reshape(-1, 4),
                "labels": np.array([CLASSES.index(d.label) + 1 for d in dets], int),
                "scores": np.array([d.score for d in dets], float),
            }
        )
    return out, ms


def confusion(
    data, preds: list[dict], threshold: float, truncation_ignore: float | None = TRUNCATION_IGNORE
) -> np.ndarray:
    """4x4 counts, rows = true (background first), columns = predicted."""
    cm = np.zeros((4, 4), int)
    for i, (gb, gl, p) in enumerate(zip(data.boxes, data.labels, preds, strict=True)):
        keep = p["scores"] >= threshold
        b, lab, s = p["boxes"][keep], p["labels"][keep], p["scores"][keep]
        pairs, ugt, udet = match_ignoring(gb, gl, ignored(data, i, truncation_ignore), b, lab, s)
        for g, d in pairs:
            cm[gl[g], lab[d]] += 1
        for g in ugt:
            cm[gl[g], 0] += 1
        for d in udet:
            cm[0, lab[d]] += 1
    return cm


def false_positives(
    data, preds: list[dict], threshold: float, truncation_ignore: float | None = TRUNCATION_IGNORE
) -> int:
    """Detections that match no ground-truth object of their class at IoU >= 0.5."""
    fp = 0
    for i, (gb, gl, p) in enumerate(zip(data.boxes, data.labels, preds, strict=True)):
        keep = p["scores"] >= threshold
        _, _, udet = match_ignoring(
            gb,
            gl,
            ignored(data, i, truncation_ignore),
            p["boxes"][keep],
            p["labels"][keep],
            p["scores"][keep],
            True,
        )
        fp += len(udet)
    return fp


def metrics_on_test_set(
    data, preds: list[dict], threshold: float, truncation_ignore: float | None
) -> tuple[dict, dict]:
    """The headline figures on a test set (first dict) and the detail beside them (second)."""
    gt, n_ignored = coco_with_ignore(data, truncation_ignore)
    results = coco_detections(preds, data.image_ids)
    coco = coco_evaluate(gt, results)
    coco_all = coco_evaluate(data.coco, results)
    cm = confusion(data, preds, threshold, truncation_ignore)
    cm_all = confusion(data, preds, threshold, None)
    total = int(cm.sum())
    correct = int(np.trace(cm[1:, 1:]))
    objects = int(cm[1:].sum())
    headline = {
        "images": len(data),
        "classification_accuracy": round(correct / total, 4) if total else 0.0,
        "confusion_matrix": cm.tolist(),
        "ap50": {k: round(v, 4) for k, v in coco["ap50"].items()},
        "map50": round(coco["map50"], 4),
        "map": round(coco["map"], 4),
    }
    detail = {
        "confusion_labels": list(LABELS),
        "objects": objects,
        "objects_correct": correct,
        "object_recall": round(correct / objects, 4) if objects else 0.0,
        "ap": {k: round(v, 4) for k, v in coco["ap"].items()},
        "false_positives_test_set": false_positives(data, preds, threshold, truncation_ignore),
        "truncation_ignore": truncation_ignore,
        "ignored_truncated_objects": n_ignored,
        "classification_accuracy_all_objects": round(
            float(np.trace(cm_all[1:, 1:]) / max(cm_all.sum(), 1)), 4
        ),
        "confusion_matrix_all_objects": cm_all.tolist(),
        "ap50_all_objects": {k: round(v, 4) for k, v in coco_all["ap50"].items()},
        "map_all_objects": round(coco_all["map"], 4),
    }
    return headline, detail


def metrics_on_distractors(
    data, preds: list[dict], threshold: float, truncation_ignore: float | None
) -> dict:
    """False positives per image on scenes that all hold unknown distractor objects."""
    fp = false_positives(data, preds, threshold, truncation_ignore)
    fp_all = false_positives(data, preds, threshold, None)
    return {
        "distractor_images": len(data),
        "false_positives_per_image": round(fp / max(len(data), 1), 4),
        "false_positives_per_image_all_objects": round(fp_all / max(len(data), 1), 4),
    }
