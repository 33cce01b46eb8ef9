r"""Crop verifier: the second look that tells our three objects from unknown look-alikes.

Faster R-CNN's box head sees each proposal as a 7x7 cell of stride-8 features. That was
enough to find and box the objects (AP@.5 >= 0.99) but not to tell a cylinder's flat top from
a ball, an ellipsoid or a hexagonal prism of the same size seen from above: those were almost
all of its false positives. The verifier re-reads every detection from the image itself: a
square crop around the box at full resolution (``CROP`` px, ``CONTEXT`` x the box side, as
R-CNN did before RoI pooling), classified by a small CNN into background, the three classes
and ``unknown`` (any other object). The detection keeps its box and takes the verifier's
class and probability as its label and score; background and unknown reject it.

    python -m grasp_detector.verifier train --data data/detection_s5 --minutes 2.5 \
        --val data/val_s4

Training crops come from the sim's detection datasets: the known objects (jittered boxes,
those the frame cuts more than ``TRUNCATION_TRAIN`` left out, since their class need not be
visible), the unknown objects' boxes (``unknown_boxes``), badly placed boxes on objects and
random boxes elsewhere (background).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torchvision.ops import nms
from tqdm import tqdm

from grasp_detector.evaluate import iou
from grasp_detector.model import CLASSES, WEIGHTS_DIR

log = logging.getLogger("grasp-detector.verifier")

CROP = 32
WIDTHS = (24, 48, 96)
CONTEXT = 1.3  # crop side / longer box side
LABELS = ("background", *CLASSES, "unknown")  # verifier classes; 0 and 4 reject a detection
UNKNOWN = len(LABELS) - 1
TRUNCATION_TRAIN = 0.6  # known objects cut more than this by the frame are not trained on
# (a little beyond the evaluation's 0.5, so objects near that line are still recognised)
DEFAULT_VERIFIER = WEIGHTS_DIR / "verifier.pt"
FORMAT = "grasp-verifier/1"


def crop_boxes(rgb: np.ndarray, boxes: np.ndarray, size: int = CROP) -> np.ndarray:
    """(N, size, size, 3) uint8 square crops centred on each box, CONTEXT x its longer side.

    Pixels beyond the image are black, so a crop also shows where the frame cuts the object.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.zeros((len(boxes), size, size, 3), np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(boxes):
        side = max(x2 - x1, y2 - y1, 4.0) * CONTEXT
        s = size / side
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        m = np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]], np.float64)
        out[i] = cv2.warpAffine(
            rgb,
            m,
            (size, size),
            flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0),
        )
    return out


class VerifierNet(nn.Module):
    """Three conv stages (24, 48, 96 channels) on a 32x32 crop, FC 128, five logits.

    About 0.25 M parameters and 6 M multiply-adds a crop: it trains in minutes on two CPU
    cores and checks the ten detections of a frame in about a millisecond.
    """

    def __init__(self, widths: tuple[int, int, int] = (24, 48, 96), hidden: int = 128) -> None:
        super().__init__()
        w1, w2, w3 = widths

        def cbr(cin: int, cout: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]

        self.features = nn.Sequential(
            *cbr(3, w1),
            nn.MaxPool2d(2),  # 16
            *cbr(w1, w2),
            nn.MaxPool2d(2),  # 8
            *cbr(w2, w3),
            nn.MaxPool2d(2),  # 4
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(w3 * (CROP // 8) ** 2, hidden),
            nn.ReLU(),
            nn.Dropout(0.1),
            nn.Linear(hidden, len(LABELS)),
        )
        self.register_buffer("mean", torch.tensor([0.5, 0.5, 0.5]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, CROP, CROP) float in [0, 1] -> (N, 5) logits over LABELS."""
        return self.head(self.features((x - self.mean) / self.std))


def to_batch(crops: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)


@dataclass
class Verifier:
    """A trained VerifierNet with its checkpoint's id and metadata."""

    net: VerifierNet
    model_id: str
    meta: dict[str, Any]

    @torch.inference_mode()
    def probabilities(self, rgb: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """(N, 5) class probabilities (LABELS order) of the boxes in one image."""
        if len(boxes) == 0:
            return np.zeros((0, len(LABELS)), np.float32)
        return F.softmax(self.net(to_batch(crop_boxes(rgb, boxes))), dim=1).numpy()


def rescore(
    rgb: np.ndarray, out: dict[str, np.ndarray], verifier: Verifier, nms_iou: float = 0.5
) -> dict[str, np.ndarray]:
    """Relabel and rescore a detector's raw output with the verifier; class-agnostic NMS.

    Each box takes the most probable of the three classes and that probability as its score
    (background and unknown lower it). Where the verifier's class differs from the
    detector's, the score is also multiplied by the detector's score for that box: a
    relabelling needs both networks' support (on the validation sets this removed a third of
    the remaining false positives and lost no object). Boxes overlapping a better one at
    IoU >= ``nms_iou`` are dropped, since the detector may have boxed one object once per
    class.
    """
    boxes = np.asarray(out["boxes"], np.float32).reshape(-1, 4)
    if len(boxes) == 0:
        return {
            "boxes": boxes,
            "labels": np.zeros(0, np.int64),
            "scores": np.zeros(0, np.float32),
        }
    p = verifier.probabilities(rgb, boxes)[:, 1 : 1 + len(CLASSES)]
    labels = p.argmax(axis=1) + 1
    scores = p.max(axis=1).astype(np.float32)
    disagree = labels != np.asarray(out["labels"])
    scores[disagree] *= np.asarray(out["scores"], np.float32)[disagree]
    keep = nms(torch.from_numpy(boxes), torch.from_numpy(scores), nms_iou).numpy()
    return {"boxes": boxes[keep], "labels": labels[keep].astype(np.int64), "scores": scores[keep]}


# --- checkpoints --------------------------------------------------------------------------


def save_verifier(net: VerifierNet, path: Path, meta: dict[str, Any]) -> str:
    """Write a checkpoint; its id is a hash of the weights."""
    buf = io.BytesIO()
    torch.save(net.state_dict(), buf)
    model_id = f"verifier-{hashlib.sha256(buf.getvalue()).hexdigest()[:8]}"
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {"format": FORMAT, "model_id": model_id, "state_dict": net.state_dict(), "meta": meta},
        path,
    )
    return model_id


def load_verifier(path: str | Path) -> Verifier:
    """Load a checkpoint written by save_verifier (eval mode); clear errors otherwise."""
    from grasp_detector.model import CheckpointError

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"verifier checkpoint {path} does not exist")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 (any unpickling failure means the same to a user)
        raise CheckpointError(f"cannot read verifier checkpoint {path}: {err}") from err
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a grasp-detector verifier checkpoint ({FORMAT})")
    net = VerifierNet(tuple(ck["meta"]["widths"]))
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return Verifier(net, ck["model_id"], ck["meta"])


# --- training -----------------------------------------------------------------------------


def _jitter(box: np.ndarray, rng: np.random.Generator, shift: float, scale: float) -> np.ndarray:
    w, h = max(box[2] - box[0], 1.0), max(box[3] - box[1], 1.0)
    cx = (box[0] + box[2]) / 2 + rng.normal(0, shift) * w
    cy = (box[1] + box[3]) / 2 + rng.normal(0, shift) * h
    w *= math.exp(rng.normal(0, scale))
    h *= math.exp(rng.normal(0, scale))
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


def sample_image(
    rgb: np.ndarray,
    boxes: np.ndarray,
    labels: np.ndarray,
    truncation: np.ndarray,
    unknown: np.ndarray,
    rng: np.random.Generator,
    n_background: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Training crops and labels of one image (boxes jittered like a detector's)."""
    size = rgb.shape[0]
    objects = np.concatenate([boxes, unknown]).reshape(-1, 4)
    out_boxes, out_labels = [], []
    for b, lab, t in zip(boxes, labels, truncation, strict=True):
        if t > TRUNCATION_TRAIN:
            continue
        out_boxes.append(_jitter(b, rng, 0.05, 0.08))
        out_labels.append(int(lab))
    for b in unknown:
        out_boxes.append(_jitter(b, rng, 0.05, 0.08))
        out_labels.append(UNKNOWN)
    for b in objects[rng.permutation(len(objects))[:1]]:  # a badly placed box on an object
        j = _jitter(b, rng, 0.45, 0.35)
        if iou(j[None], objects).max() < 0.3:
            out_boxes.append(j)
            out_labels.append(0)
    tries = 0
    while sum(1 for x in out_labels if x == 0) < n_background and tries < 20:
        tries += 1
        s = rng.uniform(12, 80)
        c = rng.uniform(0, size, 2)
        b = np.array([c[0] - s / 2, c[1] - s / 2, c[0] + s / 2, c[1] + s / 2], np.float32)
        ar = math.exp(rng.normal(0, 0.3))
        b[[0, 2]] = c[0] + (b[[0, 2]] - c[0]) * ar
        if len(objects) and iou(b[None], objects).max() >= 0.3:
            continue
        out_boxes.append(b)
        out_labels.append(0)
    crops = crop_boxes(rgb, np.array(out_boxes, np.float32).reshape(-1, 4))
    return crops, np.array(out_labels, np.int64)


def augment(crops: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Dihedral turn/flip per crop (a top-down view has no up) and colour jitter."""
    out = np.empty_like(crops)
    for i, c in enumerate(crops):
        c = np.rot90(c, int(rng.integers(4)))
        if rng.random() < 0.5:
            c = c[:, ::-1]
        c = c[..., rng.permutation(3)] if rng.random() < 0.5 else c
        f = c.astype(np.float32) * rng.uniform(0.75, 1.25) + rng.uniform(-20, 20)
        out[i] = np.clip(f, 0, 255).astype(np.uint8)
    return out


def build_epoch(data, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Every image's training crops, freshly jittered, as one array."""
    crops, labels = [], []
    for i in range(len(data)):
        unknown = data.hard[i] if data.hard else np.zeros((0, 4), np.float32)
        trunc = data.truncation[i] if data.truncation else np.zeros(len(data.boxes[i]))
        c, lab = sample_image(data.images[i], data.boxes[i], data.labels[i], trunc, unknown, rng)
        crops.append(c)
        labels.append(lab)
    return np.concatenate(crops), np.concatenate(labels)


@torch.inference_mode()
def accuracy(net: VerifierNet, crops: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Crop accuracy and reject/accept errors on a fixed crop set."""
    net.eval()
    pred = np.concatenate(
        [net(to_batch(crops[i : i + 512])).argmax(1).numpy() for i in range(0, len(crops), 512)]
    )
    reject_true = (labels == 0) | (labels == UNKNOWN)
    reject_pred = (pred == 0) | (pred == UNKNOWN)
    return {
        "crops": len(labels),
        "accuracy": round(float((pred == labels).mean()), 4),
        "object_accuracy": round(float((pred == labels)[~reject_true].mean()), 4),
        "accepted_rejects": int((reject_true & ~reject_pred).sum()),
        "rejected_objects": int((~reject_true & reject_pred).sum()),
    }


def train(args: argparse.Namespace) -> dict:
    """Train for ``args.minutes`` of wall time (cosine schedule over the time budget)."""
    from grasp_detector.engine import concat_sets, load_split

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    sets = [load_split(d, "train") for d in args.data]
    for d, s in zip(args.data, sets, strict=True):
        if s.hard is None or s.truncation is None:
            raise SystemExit(
                f"{d}: no unknown_boxes/truncation in its annotations; regenerate it with "
                "python -m grasp_sim.dataset detection (this version writes both)"
            )
    data = concat_sets(sets)
    if len(data) == 0:
        raise SystemExit("no training images in " + ", ".join(map(str, args.data)))
    val = load_split(args.val, "test")
    vc, vl = build_epoch(val, np.random.default_rng(12345))
    net = VerifierNet(WIDTHS)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    t0 = time.monotonic()
    budget = 60 * args.minutes
    step, epoch, history = 0, 0, []
    bar = tqdm(total=round(budget), unit="s", disable=args.no_progress, desc="verifier")
    done = False
    while not done:
        epoch += 1
        if epoch % 2 == 1:  # fresh box jitter every other epoch (the crops take seconds)
            crops, labels = build_epoch(data, rng)
        order = rng.permutation(len(labels))
        batch = min(args.batch, len(order))  # a tiny dataset still trains (smoke tests)
        net.train()
        total, n = 0.0, 0
        for s in range(0, len(order) - batch + 1, batch):
            idx = order[s : s + batch]
            x = to_batch(augment(crops[idx], rng))
            y = torch.from_numpy(labels[idx])
            frac = min(1.0, (time.monotonic() - t0) / budget)
            lr = args.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
            lr *= min(1.0, (step + 1) / 100)
            for g in opt.param_groups:
                g["lr"] = lr
            loss = F.cross_entropy(net(x), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            total += float(loss.detach())
            n += 1
            bar.n = min(round(time.monotonic() - t0), round(budget))
            bar.set_postfix(epoch=epoch, loss=f"{total / n:.3f}")
            if time.monotonic() - t0 >= budget:
                done = True
                break
        history.append({"epoch": epoch, "loss": round(total / max(n, 1), 4), "crops": n * batch})
        done = done or time.monotonic() - t0 >= budget
    bar.close()
    minutes = (time.monotonic() - t0) / 60
    metrics = accuracy(net, vc, vl)
    meta = {
        "widths": list(WIDTHS),
        "crop": CROP,
        "context": CONTEXT,
        "labels": list(LABELS),
        "args": json.loads(json.dumps(vars(args), default=str)),
        "data": [str(d) for d in args.data],
        "train_images": len(data),
        "epochs": epoch,
        "steps": step,
        "train_minutes": round(minutes, 2),
        "validation": metrics | {"data": str(args.val)},
        "history": history,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    model_id = save_verifier(net, args.out, meta)
    log.info("saved %s (%s) to %s", model_id, metrics, args.out)
    return {
        "model_id": model_id,
        "path": str(args.out),
        **{k: meta[k] for k in ("train_images", "epochs", "steps", "train_minutes", "validation")},
    }


def get_args_parser() -> argparse.ArgumentParser:
    """Verifier training flags."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector.verifier", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("what", choices=["train"])
    p.add_argument("--data", type=Path, action="append", required=True, help="train split here")
    p.add_argument("--val", type=Path, required=True, help="a dataset whose test split validates")
    p.add_argument("--minutes", type=float, default=2.5, help="wall-clock training budget")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--lr", type=float, default=4e-3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=DEFAULT_VERIFIER)
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI: train a verifier and print a JSON summary."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="INFO")
    print(json.dumps(train(args)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
