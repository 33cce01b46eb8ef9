"""Training loop, schedule, loss guard, batched prediction and COCO evaluation (pycocotools).

The schedule and the non-finite-loss guard serve the verifier's training as well.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from grasp_detector.model import CLASSES
from grasp_detector.presets import to_tensor
from grasp_detector_train.augment import TrainPreset


class NonFiniteLoss(RuntimeError):
    """Training produced a NaN or infinite loss; continuing would only spread it."""


def check_finite(
    loss: torch.Tensor, where: str, parts: dict[str, torch.Tensor] | None = None
) -> float:
    """The loss as a float; NonFiniteLoss naming ``where`` (and the parts) if NaN or infinite.

    Called before ``backward()`` by every training loop here (the detector's and the
    verifier's), so a bad step never reaches the weights.
    """
    value = float(loss.detach())
    if not math.isfinite(value):
        detail = ", ".join(f"{k}={float(v):.4g}" for k, v in (parts or {}).items())
        raise NonFiniteLoss(f"non-finite loss at {where}" + (f": {detail}" if detail else ""))
    return value


@dataclass
class DetectionSet:
    """A COCO split held in memory: images (uint8 RGB), boxes (x1 y1 x2 y2) and labels."""

    images: list[np.ndarray]
    boxes: list[np.ndarray]
    labels: list[np.ndarray]
    image_ids: list[int]
    records: list[dict]
    coco: dict
    path: Path
    hard: list[np.ndarray] | None = None  # boxes of unknown objects (hard negatives), if known
    truncation: list[np.ndarray] | None = None  # per box: fraction outside the frame, if known

    def __len__(self) -> int:
        return len(self.images)


def load_split(root: Path, split: str) -> DetectionSet:
    """Load ``root/<split>.json`` and its images (what grasp_sim.dataset detection writes)."""
    path = Path(root) / f"{split}.json"
    coco = json.loads(path.read_text())
    names = {c["id"]: c["name"] for c in coco["categories"]}
    if [names[i + 1] for i in range(len(CLASSES))] != list(CLASSES):
        raise ValueError(f"{path}: categories {names} are not {CLASSES} with ids 1..3")
    per_image: dict[int, list[dict]] = {im["id"]: [] for im in coco["images"]}
    for a in coco["annotations"]:
        per_image[a["image_id"]].append(a)
    images, boxes, labels, ids, trunc = [], [], [], [], []
    for im in coco["images"]:
        bgr = cv2.imread(str(Path(root) / im["file_name"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(f"cannot read {Path(root) / im['file_name']}")
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        anns = per_image[im["id"]]
        b = np.array([a["bbox"] for a in anns], np.float32).reshape(-1, 4)
        b[:, 2:] += b[:, :2]
        boxes.append(b)
        labels.append(np.array([a["category_id"] for a in anns], np.int64))
        trunc.append(np.array([a.get("truncation", 0.0) for a in anns], np.float32))
        ids.append(im["id"])
    hard = None
    sidecar = Path(root) / "distractors.json"
    if sidecar.is_file():  # datasets made before grasp_sim wrote unknown_boxes itself
        known = json.loads(sidecar.read_text())["boxes"]
        hard = [np.array(known.get(str(i), []), np.float32).reshape(-1, 4) for i in ids]
    elif coco["images"] and all("unknown_boxes" in im for im in coco["images"]):
        hard = [np.array(im["unknown_boxes"], np.float32).reshape(-1, 4) for im in coco["images"]]
    has_trunc = all("truncation" in a for a in coco["annotations"])
    return DetectionSet(
        images, boxes, labels, ids, coco["images"], coco, path, hard, trunc if has_trunc else None
    )


def concat_sets(sets: list[DetectionSet]) -> DetectionSet:
    """Several training sets as one (evaluation always uses a single COCO file)."""
    if len(sets) == 1:
        return sets[0]
    out = DetectionSet([], [], [], [], [], {}, sets[0].path, [], [])
    for s in sets:
        out.truncation += s.truncation or [np.zeros(len(b), np.float32) for b in s.boxes]
        out.hard += s.hard or [np.zeros((0, 4), np.float32) for _ in s.images]
        out.images += s.images
        out.boxes += s.boxes
        out.labels += s.labels
        out.image_ids += s.image_ids
        out.records += s.records
    return out


class Schedule:
    """Linear warm-up then cosine decay, driven by steps or by wall-clock time.

    With ``minutes`` set, progress is elapsed time over the budget, so a run on a shared CPU
    still ends annealed exactly when its time is up, however fast the epochs went.
    """

    def __init__(
        self,
        optimizer: torch.optim.Optimizer,
        lr: float,
        warmup_steps: int,
        total_steps: int | None = None,
        minutes: float | None = None,
        final_fraction: float = 0.01,
    ) -> None:
        if (total_steps is None) == (minutes is None):
            raise ValueError("give exactly one of total_steps and minutes")
        self.optimizer = optimizer
        self.lr = lr
        self.warmup = warmup_steps
        self.total = total_steps
        self.seconds = None if minutes is None else 60.0 * minutes
        self.final = final_fraction
        self.steps = 0
        self.t0 = time.monotonic()
        self.elapsed_before = 0.0  # seconds spent in earlier runs (resume)

    def progress(self) -> float:
        """Fraction of the run done, in [0, 1]."""
        if self.seconds is not None:
            done = self.elapsed_before + time.monotonic() - self.t0
            return min(1.0, done / self.seconds)
        return min(1.0, self.steps / max(1, self.total or 1))

    def done(self) -> bool:
        """Whether the budget (steps or time) is spent."""
        return self.progress() >= 1.0

    def step(self) -> float:
        """Set the learning rate for the next optimizer step and return it."""
        self.steps += 1
        cos = 0.5 * (1 + math.cos(math.pi * self.progress()))
        lr = self.lr * (self.final + (1 - self.final) * cos)
        if self.steps <= self.warmup:
            lr *= self.steps / self.warmup
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        return lr


def train_one_epoch(
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    schedule: Schedule,
    data: DetectionSet,
    preset: TrainPreset,
    rng: np.random.Generator,
    batch_size: int,
    epoch: int,
    clip_grad: float = 10.0,
    progress: bool = True,
    on_step: Callable[[int], None] | None = None,
    bf16: bool = False,
) -> dict[str, float]:
    """One pass over ``data`` in random order; stops early when the schedule's time is up.

    ``bf16`` runs the forward pass under bfloat16 autocast (the weights, the optimizer and
    the summed loss stay float32): on a CPU with AMX or AVX512-BF16 a step is faster.
    """
    model.train()
    order = rng.permutation(len(data))
    sums: dict[str, float] = {}
    n = 0
    bar = tqdm(
        range(0, len(order) - batch_size + 1, batch_size),
        desc=f"epoch {epoch}",
        unit="batch",
        disable=not progress,
        leave=False,
    )
    for start in bar:
        imgs, targets = [], []
        for i in order[start : start + batch_size]:
            k = len(data.boxes[i])
            hard = data.hard[i] if data.hard else np.zeros((0, 4), np.float32)
            t, b = preset(data.images[i], np.concatenate([data.boxes[i], hard]), rng)
            imgs.append(t)
            targets.append(
                {
                    "boxes": torch.from_numpy(b[:k]),
                    "labels": torch.from_numpy(data.labels[i]),
                    "hard_negatives": torch.from_numpy(b[k:]),
                }
            )
        lr = schedule.step()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            losses = model(imgs, targets)
        losses = {k: v.float() for k, v in losses.items()}
        loss = sum(losses.values())
        check_finite(loss, f"epoch {epoch}, step {schedule.steps} (lr {lr:.3g})", losses)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip_grad)
        optimizer.step()
        n += 1
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
        sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
        bar.set_postfix(loss=f"{sums['loss'] / n:.3f}", lr=f"{lr:.2e}")
        if on_step:
            on_step(schedule.steps)
        if schedule.done():
            break
    bar.close()
    return {k: v / max(n, 1) for k, v in sums.items()} | {"batches": n}


@torch.inference_mode()
def predict(
    model: torch.nn.Module, images: list[np.ndarray], batch_size: int = 8
) -> list[dict[str, np.ndarray]]:
    """Boxes (x1 y1 x2 y2), labels (1..3) and scores for each image, as numpy arrays."""
    model.eval()
    out = []
    for start in range(0, len(images), batch_size):
        batch = [to_tensor(im) for im in images[start : start + batch_size]]
        out.extend({k: v.numpy() for k, v in r.items()} for r in model(batch))
    return out


def coco_detections(predictions: list[dict[str, np.ndarray]], image_ids: list[int]) -> list[dict]:
    """Predictions in COCO results format (bbox as x, y, w, h)."""
    res = []
    for img_id, p in zip(image_ids, predictions, strict=True):
        for box, label, score in zip(p["boxes"], p["labels"], p["scores"], strict=True):
            x1, y1, x2, y2 = (float(v) for v in box)
            res.append(
                {
                    "image_id": int(img_id),
                    "category_id": int(label),
                    "bbox": [x1, y1, x2 - x1, y2 - y1],
                    "score": float(score),
                }
            )
    return res


def coco_evaluate(coco_gt: dict, results: list[dict]) -> dict:
    """AP from pycocotools: mAP@[.5:.95], mAP@.5, and per-class AP@.5 and AP@[.5:.95]."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {
            k: v
            for k, v in coco_gt.items()
            if k in ("images", "annotations", "categories", "info", "licenses")
        }
        gt.createIndex()
        if not results:
            return {
                "map": 0.0,
                "map50": 0.0,
                "ap50": dict.fromkeys(CLASSES, 0.0),
                "ap": dict.fromkeys(CLASSES, 0.0),
            }
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    prec = ev.eval["precision"]  # (T iou, R recall, K classes, A areas, M maxdets)
    ap50, ap = {}, {}
    for k, cat in enumerate(ev.params.catIds):
        name = CLASSES[cat - 1]
        p50 = prec[0, :, k, 0, -1]
        pall = prec[:, :, k, 0, -1]
        ap50[name] = float(np.mean(p50[p50 > -1])) if np.any(p50 > -1) else float("nan")
        ap[name] = float(np.mean(pall[pall > -1])) if np.any(pall > -1) else float("nan")
    return {
        "map": float(ev.stats[0]),
        "map50": float(ev.stats[1]),
        "ap50": ap50,
        "ap": ap,
    }


def evaluate(model: torch.nn.Module, data: DetectionSet, batch_size: int = 8) -> dict:
    """COCO metrics of ``model`` on one split."""
    preds = predict(model, data.images, batch_size)
    return coco_evaluate(data.coco, coco_detections(preds, data.image_ids))
