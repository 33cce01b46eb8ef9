r"""Train the crop verifier (grasp_detector.verifier) on grasp_sim detection datasets.

    python -m grasp_detector_train.verifier_train train --data data/detection_s5 --minutes 2.5 \
        --val data/val_s4

The served verifiers' flags are in recipe.toml (``grasp_detector_train.recipe replay``).
Training crops come from the sim's detection datasets: the known objects (jittered boxes,
those the frame cuts more than ``TRUNCATION_TRAIN`` left out, since their class need not be
visible), the unknown objects' boxes (``unknown_boxes``), badly placed boxes on objects,
boxes on cast shadows (``shadow_boxes``, where the dataset has them), a pair's mined false
positives (``false_boxes``, grasp_detector_train.mine) and random boxes elsewhere (background). The learning rate follows the detector's schedule
(engine.Schedule on wall-clock time: ``WARMUP_STEPS`` of warm-up, cosine down to
``FINAL_LR_FRACTION``), and a NaN or infinite loss stops the run before it reaches the
weights (engine.check_finite), as in the detector's training.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from grasp_bus.messages import camera_height
from grasp_detector.boxes import iou, jitter
from grasp_detector.checkpoint import save_verifier
from grasp_detector.verifier import (
    CONTEXT,
    CROP,
    LABELS,
    UNKNOWN,
    WIDTHS,
    VerifierNet,
    box_geometry,
    crop_boxes,
    metric_side,
    to_batch,
    turn_geometry,
)
from grasp_detector_train.engine import (
    DetectionSet,
    NonFiniteLoss,
    Schedule,
    check_finite,
    concat_sets,
    load_split,
)
from grasp_sim.camera import record_camera

log = logging.getLogger("grasp-detector.verifier")

TRUNCATION_TRAIN = 0.8  # known objects cut more than this by the frame are not trained on
# (issue 15: objects a quarter in view must be labelled; a little beyond, so those near 0.75 are)
WARMUP_STEPS = 100
MINED_REPEATS = 3  # crops per mined false positive and epoch (sample_image)
FINAL_LR_FRACTION = 0.02  # of the peak learning rate, at the end of the budget


def sample_image(
    rgb: np.ndarray,
    boxes: np.ndarray,
    labels: np.ndarray,
    truncation: np.ndarray,
    unknown: np.ndarray,
    rng: np.random.Generator,
    n_background: int = 1,
    crop: int = CROP,
    context: float = CONTEXT,
    bait: np.ndarray | None = None,
    mined: np.ndarray | None = None,
    missed: np.ndarray | None = None,
    min_side: float = 0.0,
    box_channel: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training crops, labels and box geometry of one image (boxes jittered like a detector's).

    ``min_side``: the narrowest crop in px (verifier.metric_side; 0: box-relative only).

    ``bait``: boxes known to hold no object (the dataset's ``shadow_boxes``, on cast
    shadows); up to two of them, lightly jittered, join as background where they overlap no
    object. ``mined``: a pair's own false positives (the dataset's ``false_boxes``,
    grasp_detector_train.mine); each joins ``MINED_REPEATS`` times, differently jittered, as they
    are rare (about one image in 35) and are the mistakes that matter. ``missed``: the
    objects that pair did not find (``missed_boxes``, ``[x1, y1, x2, y2, label]``), each
    ``MINED_REPEATS`` more times as its class.
    """
    size = rgb.shape[0]
    objects = np.concatenate([boxes, unknown]).reshape(-1, 4)
    out_boxes, out_labels = [], []
    for b, lab, t in zip(boxes, labels, truncation, strict=True):
        if t > TRUNCATION_TRAIN:
            continue
        out_boxes.append(jitter(b, rng, 0.05, 0.08))
        out_labels.append(int(lab))
    for b in unknown:
        out_boxes.append(jitter(b, rng, 0.05, 0.08))
        out_labels.append(UNKNOWN)
    for b in objects[rng.permutation(len(objects))[:1]]:  # a badly placed box on an object
        j = jitter(b, rng, 0.45, 0.35)
        if iou(j[None], objects).max() < 0.3:
            out_boxes.append(j)
            out_labels.append(0)
    free = []  # boxes known to hold no object; no draw without them: old runs stay as they were
    if bait is not None and len(bait):
        free.append(bait[rng.permutation(len(bait))[:2]])
    if mined is not None and len(mined):
        free.append(np.repeat(mined, MINED_REPEATS, axis=0))
    for b in np.concatenate(free) if free else ():
        j = jitter(b, rng, 0.05, 0.08)
        if not len(objects) or iou(j[None], objects).max() < 0.3:
            out_boxes.append(j)
            out_labels.append(0)
    if missed is not None and len(missed):
        for b in np.repeat(missed, MINED_REPEATS, axis=0):
            out_boxes.append(jitter(b[:4], rng, 0.05, 0.08))
            out_labels.append(int(b[4]))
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
    b = np.array(out_boxes, np.float32).reshape(-1, 4)
    crops = crop_boxes(rgb, b, crop, context, min_side, box_channel)
    return crops, np.array(out_labels, np.int64), box_geometry(b, size)


def augment(
    crops: np.ndarray, geom: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Dihedral turn/flip per crop (a top-down view has no up) and colour jitter.

    The box geometry turns with its crop, as if the whole frame had been turned
    (verifier.turn_geometry).
    """
    out = np.empty_like(crops)
    g = geom.copy()
    for i, c in enumerate(crops):
        k = int(rng.integers(4))
        c = np.rot90(c, k)
        mirror = rng.random() < 0.5
        if mirror:
            c = c[:, ::-1]
        g[i] = turn_geometry(g[i], k, mirror)
        rgb = c[..., :3]  # a box channel (box_mask) is turned with the crop, never recoloured
        rgb = rgb[..., rng.permutation(3)] if rng.random() < 0.5 else rgb
        f = rgb.astype(np.float32) * rng.uniform(0.75, 1.25) + rng.uniform(-20, 20)
        out[i, ..., :3] = np.clip(f, 0, 255).astype(np.uint8)
        out[i, ..., 3:] = c[..., 3:]
    return out, g


def image_min_sides(data: DetectionSet, metric: float) -> np.ndarray:
    """Each image's narrowest crop (px) for a ``metric`` window (zeros without one).

    The window needs each image's camera (grasp_sim.camera.record_camera: its height and
    focal length); a dataset made before the height was recorded cannot train a
    ``--metric`` verifier, and says so.
    """
    if not metric:
        return np.zeros(len(data))
    out = np.zeros(len(data))
    for i, rec in enumerate(data.records):
        cam = record_camera(rec)
        if cam is None:
            raise SystemExit(
                f"image {rec.get('file_name', i)} has no camera_height: --metric needs "
                "datasets made by this version of python -m grasp_sim.dataset detection"
            )
        out[i] = metric_side(camera_height(cam), metric, cam.fx)
    return out


def build_epoch(
    data: DetectionSet,
    rng: np.random.Generator,
    crop: int = CROP,
    context: float = CONTEXT,
    metric: float = 0.0,
    box_channel: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every image's training crops, freshly jittered, with labels and geometry, as arrays."""
    crops, labels, geom = [], [], []
    sides = image_min_sides(data, metric)
    for i in range(len(data)):
        unknown = data.hard[i] if data.hard else np.zeros((0, 4), np.float32)
        trunc = data.truncation[i] if data.truncation else np.zeros(len(data.boxes[i]))
        bait = data.records[i].get("shadow_boxes", [])
        mined = data.records[i].get("false_boxes", [])
        c, lab, g = sample_image(
            data.images[i], data.boxes[i], data.labels[i], trunc, unknown, rng,
            crop=crop, context=context, bait=np.array(bait, np.float32).reshape(-1, 4),
            mined=np.array(mined, np.float32).reshape(-1, 4),
            missed=np.array(data.records[i].get("missed_boxes", []), np.float32).reshape(-1, 5),
            min_side=sides[i], box_channel=box_channel,
        )  # fmt: skip
        crops.append(c)
        labels.append(lab)
        geom.append(g)
    return np.concatenate(crops), np.concatenate(labels), np.concatenate(geom)


@torch.inference_mode()
def accuracy(
    net: VerifierNet, crops: np.ndarray, labels: np.ndarray, geom: np.ndarray
) -> dict[str, float]:
    """Crop accuracy and reject/accept errors on a fixed crop set."""
    net.eval()
    pred = np.concatenate(
        [
            net(to_batch(crops[i : i + 512]), torch.from_numpy(geom[i : i + 512])).argmax(1).numpy()
            for i in range(0, len(crops), 512)
        ]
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


def load_training_data(args: argparse.Namespace) -> DetectionSet:
    """The --data train splits as one set; they must carry unknown_boxes and truncation."""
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
    return data


def fit(
    net: VerifierNet, data: DetectionSet, args: argparse.Namespace, rng: np.random.Generator
) -> tuple[int, int, list[dict]]:
    """Train ``net`` for ``args.minutes`` of wall time: (epochs, steps, per-epoch history).

    Raises NonFiniteLoss (before the bad step is applied) if the loss is NaN or infinite.
    """
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    schedule = Schedule(
        opt, args.lr, WARMUP_STEPS, minutes=args.minutes, final_fraction=FINAL_LR_FRACTION
    )
    budget = 60 * args.minutes
    epoch, history = 0, []
    bar = tqdm(total=round(budget), unit="s", disable=args.no_progress, desc="verifier")
    while not schedule.done():
        epoch += 1
        if epoch % 2 == 1:  # fresh box jitter every other epoch (the crops take seconds)
            crops, labels, geom = build_epoch(
                data, rng, args.crop, args.context, args.metric, net.box_channel
            )
        order = rng.permutation(len(labels))
        batch = min(args.batch, len(order))  # a tiny dataset still trains (smoke tests)
        net.train()
        total, n = 0.0, 0
        for s in range(0, len(order) - batch + 1, batch):
            idx = order[s : s + batch]
            c, g = augment(crops[idx], geom[idx], rng)
            y = torch.from_numpy(labels[idx])
            lr = schedule.step()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
                logits = net(to_batch(c), torch.from_numpy(g))
            loss = F.cross_entropy(logits.float(), y)
            value = check_finite(
                loss, f"verifier epoch {epoch}, step {schedule.steps} (lr {lr:.3g})"
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += value
            n += 1
            bar.n = min(round(time.monotonic() - schedule.t0), round(budget))
            bar.set_postfix(epoch=epoch, loss=f"{total / n:.3f}")
            if schedule.done():
                break
        history.append({"epoch": epoch, "loss": round(total / max(n, 1), 4), "crops": n * batch})
    bar.close()
    return epoch, schedule.steps, history


def train(args: argparse.Namespace) -> dict:
    """Train for ``args.minutes`` of wall time, validate, save to ``args.out``; a summary."""
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    data = load_training_data(args)
    val = load_split(args.val, "test")
    vc, vl, vg = build_epoch(
        val, np.random.default_rng(12345), args.crop, args.context, args.metric, args.box_channel
    )
    net = VerifierNet(WIDTHS, geometry=args.geometry, crop=args.crop, box_channel=args.box_channel)
    t0 = time.monotonic()
    epochs, steps, history = fit(net, data, args, rng)
    minutes = (time.monotonic() - t0) / 60
    metrics = accuracy(net, vc, vl, vg)
    meta = {
        "widths": list(WIDTHS),
        "geometry": net.geometry,
        "crop": args.crop,
        "context": args.context,
        "metric": args.metric,
        "box_channel": net.box_channel,
        "labels": list(LABELS),
        "args": json.loads(json.dumps(vars(args), default=str)),
        "data": [str(d) for d in args.data],
        "train_images": len(data),
        "epochs": epochs,
        "steps": steps,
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
        prog="python -m grasp_detector_train.verifier_train", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("what", choices=["train"])
    p.add_argument("--data", type=Path, action="append", required=True, help="train split here")
    p.add_argument("--val", type=Path, required=True, help="a dataset whose test split validates")
    p.add_argument("--minutes", type=float, default=2.5, help="wall-clock training budget")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--lr", type=float, default=4e-3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/detector/verifier.pt"),
        help="the checkpoint (never the served weights/ unless named; recipe replay --install)",
    )
    p.add_argument(
        "--geometry",
        action="store_true",
        help="also give the network the box's place and size in the frame (box_geometry); "
        "off in the shipped recipe: it did not help on validation (issue 15)",
    )
    p.add_argument("--crop", type=int, default=CROP, help="crop side in pixels (a multiple of 8)")
    p.add_argument(
        "--context", type=float, default=CONTEXT, help="crop side / the box's longer side"
    )
    p.add_argument(
        "--bf16",
        action="store_true",
        help="bfloat16 autocast for the forward pass: about 1.4x the steps per minute on a "
        "CPU with AMX/AVX512-BF16; the weights stay float32",
    )
    p.add_argument(
        "--metric",
        type=float,
        default=0.0,
        help="crop at least this many metres wide (at 3 cm above the table; needs each "
        "image's camera_height), so a crop shows an object's true size (issue 15); 0: off",
    )
    p.add_argument(
        "--box-channel",
        action="store_true",
        help="a fourth crop channel holds the detector's box (verifier.box_mask), so its size "
        "stays readable where the object's edges are faint (issue 15, ninth round)",
    )
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    """CLI: train a verifier and print a JSON summary; exit 1 on a non-finite loss."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="INFO")
    try:
        res = train(args)
    except NonFiniteLoss as err:
        log.error("%s: stopping; nothing was saved", err)
        return 1
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
