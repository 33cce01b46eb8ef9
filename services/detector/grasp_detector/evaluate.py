r"""Evaluate a detector on a fresh sim test set: classification, COCO AP, false positives.

    python -m grasp_detector.evaluate --weights W --n 200 --seed 1000 --json
    python -m grasp_detector.evaluate --model classic --n 200 --seed 1000 --json

Generates ``--n`` scenes with grasp_sim (seed S, the sim's usual 30 % distractor scenes) or
reads ``--data DIR`` (its test split), plus ``--distractor-n`` scenes that all hold unknown
distractor objects (seed S+1). Prints one JSON object; writes the confusion matrix (the
paper's figure 4) and example detections (figure 5) as PNGs under ``--out``.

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
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from grasp_bus.report import print_report
from grasp_detector.detect import (
    DEFAULT_SCORE_THRESHOLD,
    MODELS,
    Detector,
    add_verifier_arg,
    make_detector,
)

log = logging.getLogger("grasp-detector.evaluate")

CLASSES = ("cylinder", "parallelepiped", "toroid")
LABELS = ("background", *CLASSES)
TRUNCATION_IGNORE = 0.5  # objects more than half outside the frame are ignore regions


def _overlaps(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection matrix of boxes a (N, 4) and b (M, 4), x1 y1 x2 y2, and both areas."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    return inter, np.prod(a[:, 2:] - a[:, :2], axis=1), np.prod(b[:, 2:] - b[:, :2], axis=1)


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of boxes a (N, 4) and b (M, 4), x1 y1 x2 y2."""
    inter, area_a, area_b = _overlaps(a, b)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def ioa(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Share of each box of a inside each box of b (COCO's overlap with a crowd region)."""
    inter, area_a, _ = _overlaps(a, b)
    return inter / np.maximum(area_a[:, None], 1e-9)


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


def run_detector(detector: Detector, images: list[np.ndarray]) -> tuple[list[dict], list[float]]:
    """All detections (no threshold) of every image as arrays, and per-image latency in ms."""
    out, ms = [], []
    for im in images:
        t = time.perf_counter()
        dets = detector.detect(im, score_threshold=0.0)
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


def plot_confusion(cm: np.ndarray, path: Path, title: str) -> None:
    """The paper's figure 4: counts and row percentages, background included."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = cm.sum(axis=1, keepdims=True)
    pct = np.divide(cm, rows, out=np.zeros(cm.shape, float), where=rows > 0)
    fig, ax = plt.subplots(figsize=(5.6, 4.8))
    ax.imshow(pct, cmap="Blues", vmin=0, vmax=1)
    for i in range(4):
        for j in range(4):
            if i == 0 and j == 0:
                continue
            ax.text(
                j,
                i,
                f"{cm[i, j]}\n{100 * pct[i, j]:.1f}%" if rows[i, 0] else f"{cm[i, j]}",
                ha="center",
                va="center",
                color="white" if pct[i, j] > 0.6 else "black",
                fontsize=9,
            )
    ax.set_xticks(range(4), LABELS, rotation=30, ha="right")
    ax.set_yticks(range(4), LABELS)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_examples(
    panels: list[tuple[np.ndarray, dict, str]], path: Path, threshold: float, title: str
) -> None:
    """The paper's figure 5: images with their detections (class and score) drawn on.

    Ignore regions (objects more than half outside the frame) are dashed grey boxes.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    colours = {1: "#ff3030", 2: "#30a0ff", 3: "#30ff60"}
    cols = 4
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (img, p, caption) in zip(axes.ravel(), panels, strict=False):
        ax.imshow(img)
        for x1, y1, x2, y2 in p.get("ignored", ()):  # ignore regions: objects mostly cut off
            ax.add_patch(
                Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="#888888", lw=1, ls="--")
            )
        for box, lab, s in zip(p["boxes"], p["labels"], p["scores"], strict=True):
            if s < threshold:
                continue
            x1, y1, x2, y2 = box
            c = colours[int(lab)]
            ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec=c, lw=1.5))
            ax.text(
                x1,
                max(y1 - 2, 6),
                f"{CLASSES[int(lab) - 1]} {s:.2f}",
                color="black",
                fontsize=7,
                bbox={"facecolor": c, "alpha": 0.8, "pad": 1, "lw": 0},
            )
        ax.set_title(caption, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def generate(n: int, seed: int, out: Path, distractor_p: float) -> Path:
    """A fresh test set from the sim (all ``n`` images in test.json)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from grasp_sim.dataset import make_detection

    make_detection(n, n, seed, out, distractor_p=distractor_p, progress=False)
    return out


def evaluate_detector(
    detector: Detector,
    data,
    distractor_data,
    threshold: float,
    out_dir: Path | None,
    name: str = "",
    truncation_ignore: float | None = TRUNCATION_IGNORE,
) -> dict:
    """Every metric of one detector on a test set and a distractor set."""
    from grasp_detector.engine import coco_detections, coco_evaluate

    preds, ms = run_detector(detector, data.images)
    gt, n_ignored = coco_with_ignore(data, truncation_ignore)
    results = coco_detections(preds, data.image_ids)
    coco = coco_evaluate(gt, results)
    coco_all = coco_evaluate(data.coco, results)
    cm = confusion(data, preds, threshold, truncation_ignore)
    cm_all = confusion(data, preds, threshold, None)
    total = int(cm.sum())
    correct = int(np.trace(cm[1:, 1:]))
    objects = int(cm[1:].sum())
    res: dict = {
        "images": len(data),
        "classification_accuracy": round(correct / total, 4) if total else 0.0,
        "confusion_matrix": cm.tolist(),
        "ap50": {k: round(v, 4) for k, v in coco["ap50"].items()},
        "map50": round(coco["map50"], 4),
        "map": round(coco["map"], 4),
    }
    if distractor_data is not None:
        dpreds, _ = run_detector(detector, distractor_data.images)
        fp = false_positives(distractor_data, dpreds, threshold, truncation_ignore)
        fp_all = false_positives(distractor_data, dpreds, threshold, None)
        res["distractor_images"] = len(distractor_data)
        res["false_positives_per_image"] = round(fp / max(len(distractor_data), 1), 4)
        res["false_positives_per_image_all_objects"] = round(
            fp_all / max(len(distractor_data), 1), 4
        )
    res |= {
        "model": detector.model_id,
        "score_threshold": threshold,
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
        "inference_ms_p50": round(float(np.median(ms)), 2),
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        cm_path = out_dir / f"confusion_{name or 'detector'}.png"
        ignored_note = f", {n_ignored} cut-off objects ignored" if n_ignored else ""
        plot_confusion(cm, cm_path, f"{detector.model_id}\n{len(data)} test images{ignored_note}")

        def ign(d, i: int) -> np.ndarray:
            return d.boxes[i][ignored(d, i, truncation_ignore)]

        n_test = min(8, len(data))
        panels = [
            (data.images[i], preds[i] | {"ignored": ign(data, i)}, f"test {data.image_ids[i]}")
            for i in range(n_test)
        ]
        if distractor_data is not None:
            panels += [
                (
                    distractor_data.images[i],
                    dpreds[i] | {"ignored": ign(distractor_data, i)},
                    f"distractors {i}",
                )
                for i in range(min(4, len(distractor_data)))
            ]
        ex_path = out_dir / f"examples_{name or 'detector'}.png"
        plot_examples(panels, ex_path, threshold, f"{detector.model_id} (score >= {threshold})")
        res["figures"] = [str(cm_path), str(ex_path)]
    return res


def get_args_parser() -> argparse.ArgumentParser:
    """Evaluation flags."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector.evaluate", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--model", choices=MODELS, default="faster-rcnn")
    p.add_argument("--weights", default=None, help="checkpoint (default: the shipped one)")
    add_verifier_arg(p)
    p.add_argument("--n", type=int, default=200, help="test images to generate")
    p.add_argument("--seed", type=int, default=1000, help="sim seed of the test set (fresh!)")
    p.add_argument("--data", type=Path, default=None, help="use DIR/test.json instead")
    p.add_argument(
        "--distractor-n",
        type=int,
        default=100,
        help="scenes that all hold distractors (seed S+1), for false positives; 0 = skip",
    )
    p.add_argument("--score-threshold", type=float, default=DEFAULT_SCORE_THRESHOLD)
    p.add_argument(
        "--truncation-ignore",
        type=float,
        default=TRUNCATION_IGNORE,
        help="objects cut by the frame more than this are ignore regions; 1 = count all",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=Path, default=Path("out/detector/eval"), help="figures here")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    return p


def main(argv: list[str] | None = None) -> int:
    """Generate (or load) the test sets, evaluate, print JSON, write the figures."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="WARNING" if args.json else "INFO")
    if args.model == "faster-rcnn":
        import torch

        torch.set_num_threads(args.threads)
    from grasp_detector.engine import load_split

    detector = make_detector(args.model, args.weights, args.score_threshold, args.verifier)
    with tempfile.TemporaryDirectory(prefix="grasp-det-eval-") as tmp:
        if args.data is not None:
            data = load_split(args.data, "test")
        else:
            data = load_split(generate(args.n, args.seed, Path(tmp) / "test", 0.3), "test")
        distractors = None
        if args.distractor_n > 0:
            droot = generate(args.distractor_n, args.seed + 1, Path(tmp) / "distractors", 1.0)
            distractors = load_split(droot, "test")
        res = evaluate_detector(
            detector,
            data,
            distractors,
            args.score_threshold,
            args.out,
            args.model,
            None if args.truncation_ignore >= 1 else args.truncation_ignore,
        )
    res["seed"] = None if args.data is not None else args.seed
    res["data"] = str(args.data) if args.data is not None else f"sim seed {args.seed}"
    print_report(res, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
