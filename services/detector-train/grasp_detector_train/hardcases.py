"""Recall on the hard cases (grasp_sim.hard) and by how much the frame cuts an object.

A hard-case image is about one object, its subject (``subject: true`` on its annotation).
Per case: the subject's recall (a detection at IoU >= 0.5 with score >= threshold, whatever
its label), its accuracy (that detection has the right label), the same over every object
of those images, and false positives per image (detections matching no object of their
class). No ignore rule: every annotated object counts, however much of it is cut.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grasp_detector_train.metrics import match

TRUNCATION_BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))


def _kept(p: dict, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    keep = p["scores"] >= threshold
    return p["boxes"][keep], p["labels"][keep], p["scores"][keep]


def outcomes(gb: np.ndarray, gl: np.ndarray, p: dict, threshold: float) -> tuple[list, int]:
    """Per ground-truth object: 'correct', 'wrong' (found, other label) or 'missed'; and FPs."""
    b, lab, s = _kept(p, threshold)
    pairs, _, _ = match(gb, gl, b, lab, s)
    out = ["missed"] * len(gb)
    for g, d in pairs:
        out[g] = "correct" if lab[d] == gl[g] else "wrong"
    _, _, fp = match(gb, gl, b, lab, s, same_class=True)
    return out, len(fp)


def image_annotations(data, i: int) -> list[dict]:
    """Image i's COCO annotations, in the order of data.boxes[i] (engine.load_split's)."""
    index = getattr(data, "_anns_by_image", None)
    if index is None:
        index = {}
        for a in data.coco["annotations"]:
            index.setdefault(a["image_id"], []).append(a)
        data._anns_by_image = index
    return index.get(data.image_ids[i], [])


def subject_index(data, i: int) -> int | None:
    """Index (in data.boxes[i]) of image i's hard-case subject, None if it has none."""
    for k, a in enumerate(image_annotations(data, i)):
        if a.get("subject"):
            return k
    return None


def _rate(n: int, d: int) -> float | None:
    return round(n / d, 4) if d else None


def case_metrics(data, preds: list[dict], threshold: float) -> dict:
    """The subject's recall and accuracy, every object's, and FPs per image, over ``data``."""
    subj = {"correct": 0, "wrong": 0, "missed": 0}
    every = {"correct": 0, "wrong": 0, "missed": 0}
    fps, cut, occ, missed = 0, [], [], []
    for i, p in enumerate(preds):
        res, fp = outcomes(data.boxes[i], data.labels[i], p, threshold)
        fps += fp
        for r in res:
            every[r] += 1
        k = subject_index(data, i)
        if k is None:
            continue
        subj[res[k]] += 1
        cut.append(float(data.truncation[i][k]) if data.truncation else 0.0)
        occ.append(float(image_annotations(data, i)[k].get("occlusion", 0.0)))
        if res[k] != "correct":
            missed.append(i)
    n_s, n_e = sum(subj.values()), sum(every.values())
    return {
        "images": len(preds),
        "subjects": n_s,
        "subject_recall": _rate(subj["correct"] + subj["wrong"], n_s),
        "subject_accuracy": _rate(subj["correct"], n_s),
        "subject_truncation_mean": round(float(np.mean(cut)), 3) if cut else None,
        "subject_occlusion_mean": round(float(np.mean(occ)), 3) if occ else None,
        "objects": n_e,
        "object_recall": _rate(every["correct"] + every["wrong"], n_e),
        "object_accuracy": _rate(every["correct"], n_e),
        "false_positives_per_image": _rate(fps, len(preds)),
        "failed_images": missed,
    }


def recall_by_truncation(data, preds: list[dict], threshold: float) -> dict:
    """Recall with the right label of every object, binned by how much the frame cuts it."""
    hits = {b: [0, 0] for b in TRUNCATION_BINS}
    for i, p in enumerate(preds):
        res, _ = outcomes(data.boxes[i], data.labels[i], p, threshold)
        trunc = data.truncation[i] if data.truncation else np.zeros(len(res))
        for r, t in zip(res, trunc, strict=True):
            for lo, hi in TRUNCATION_BINS:
                if (lo < t <= hi) or (lo == 0 and t == 0):
                    hits[(lo, hi)][0] += r == "correct"
                    hits[(lo, hi)][1] += 1
                    break
    return {
        f"cut_{int(lo * 100)}_{int(hi * 100)}": {"objects": n, "recall": _rate(k, n)}
        for (lo, hi), (k, n) in hits.items()
    }


def case_figure(
    data, preds: list[dict], metrics: dict, path: Path, case: str, model_id: str, threshold: float
) -> str:
    """Eight images of one case, its failures first; the subject's true box dashed yellow."""
    from grasp_detector_train.figures import plot_examples

    order = list(metrics["failed_images"]) + [
        i for i in range(len(preds)) if i not in metrics["failed_images"]
    ]
    panels = []
    for i in order[:8]:
        k = subject_index(data, i)
        subject = data.boxes[i][[k]] if k is not None else np.zeros((0, 4))
        status = "missed" if i in metrics["failed_images"] else "found"
        panels.append((data.images[i], preds[i] | {"subject": subject}, f"{case} {i}: {status}"))
    rec = metrics["subject_accuracy"]
    title = (
        f"{model_id}: {case}, subject found with its label in "
        f"{metrics['subjects'] and round(100 * (rec or 0), 1)}% of {metrics['subjects']}"
    )
    plot_examples(panels, path, threshold, title)
    return str(path)
