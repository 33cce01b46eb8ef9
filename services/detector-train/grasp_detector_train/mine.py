r"""Mine a detector pair's mistakes on sim datasets it was not trained on.

    python -m grasp_detector_train.mine --data data/d45 --data data/d47 \
        --weights out/detector/v6/export/detector.pt --verifier out/detector/v6/export/verifier.pt

Why: boxes drawn by rule (random boxes, ``shadow_boxes`` on bare cast shadows) did not teach
the verifier what the detector actually takes for an object on the bare table: the
``--shadow-negatives`` pair still called 9 of 200 distractor images' gripper shadows and
table patches objects (weights/CHANGELOG.md, fourth round), and mining its own training images found
only 73 such boxes in 6,000 (it had learnt them). On fresh scenes it makes them.

Each image of the datasets' train (and test) split gets ``false_boxes``: the boxes, after the
pair's flips, that overlap no object (IoU < ``MAX_IOU`` with every known and unknown box,
however cut) and that either the Faster R-CNN alone or the pair scored at least
``--min-score``. The verifier trains on them as background (verifier_train.sample_image's
``bait``) and ``train --false-negatives`` adds them to the Faster R-CNN's hard negatives. The
JSON files are rewritten in place; ``info.false_boxes`` names the pair that mined them.

The other way round, each image also gets ``missed_boxes`` (``[x1, y1, x2, y2, label]``): its
known objects at most ``MISS_TRUNCATION`` cut by the frame that the pair did not find with
their label (IoU >= 0.5, score >= ``MISS_SCORE``), most of them a cylinder seen from above that
the verifier took for the unknown disc, pale on a pale table or half in a shadow (fifth
round). The verifier trains on each several times (verifier_train.MINED_REPEATS).

``--subset OUT`` also writes a dataset of only the images that hold a mined mistake (their
images hard-linked where the file system allows). Why: the served pair misses about one
whole object in 1,200, so finding a few dozen takes tens of thousands of fresh scenes, and
training the verifier on all of them would cost its budget epochs over images it already
gets right (ninth round).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from grasp_bus.messages import SCORE_THRESHOLD, CameraModel
from grasp_detector.boxes import iou

log = logging.getLogger("grasp-detector.mine")

MAX_IOU = 0.3  # a mined box overlaps every object less than this (as the verifier's background)
MERGE_IOU = 0.6  # mined boxes of one image overlapping more than this are one box
MISS_TRUNCATION = 0.75  # objects cut more than this need not be found (issue 15's bar)
MISS_SCORE = SCORE_THRESHOLD  # a miss is what the served threshold would miss


def _object_boxes(record: dict, anns: list[dict]) -> np.ndarray:
    """Every object of an image, known (however cut) and unknown, as (N, 4) x1y1x2y2."""
    known = np.array([a["bbox"] for a in anns], np.float32).reshape(-1, 4)
    known[:, 2:] += known[:, :2]
    unknown = np.array(record.get("unknown_boxes", []), np.float32).reshape(-1, 4)
    return np.concatenate([known, unknown])


def false_boxes(
    raw: dict[str, np.ndarray], pair: dict[str, np.ndarray], objects: np.ndarray, min_score: float
) -> np.ndarray:
    """Boxes of one image that no object is under and that either output scored >= min_score.

    ``raw``: the Faster R-CNN's own detections; ``pair``: after the verifier's rescoring.
    Overlapping ones (IoU > MERGE_IOU) are kept once, the highest-scored first.
    """
    cand, scores = [], []
    for out in (raw, pair):
        keep = np.asarray(out["scores"]) >= min_score
        cand.append(np.asarray(out["boxes"], np.float32).reshape(-1, 4)[keep])
        scores.append(np.asarray(out["scores"], np.float32)[keep])
    boxes, s = np.concatenate(cand), np.concatenate(scores)
    if len(boxes) and len(objects):
        free = iou(boxes, objects).max(1) < MAX_IOU
        boxes, s = boxes[free], s[free]
    kept: list[np.ndarray] = []
    for i in np.argsort(-s):
        if not kept or iou(boxes[i][None], np.array(kept)).max() <= MERGE_IOU:
            kept.append(boxes[i])
    return np.array(kept, np.float32).reshape(-1, 4)


def missed_boxes(pair: dict[str, np.ndarray], anns: list[dict]) -> list[list[float]]:
    """``[x1, y1, x2, y2, label]`` of the known objects the pair did not find with their label."""
    boxes = np.asarray(pair["boxes"], np.float32).reshape(-1, 4)
    ok = np.asarray(pair["scores"]) >= MISS_SCORE
    out = []
    for a in anns:
        if a.get("truncation", 0.0) > MISS_TRUNCATION:
            continue
        g = np.array(a["bbox"], np.float32)
        g[2:] += g[:2]
        same = ok & (np.asarray(pair["labels"]) == a["category_id"])
        if not same.any() or iou(g[None], boxes[same]).max() < 0.5:
            out.append([*(round(float(v), 1) for v in g), int(a["category_id"])])
    return out


class Miner:
    """The pair's raw and rescored outputs from one pass of the Faster R-CNN (with flips)."""

    def __init__(self, weights: str | Path, verifier: str | Path) -> None:
        from grasp_detector.detect import FasterRCNNDetector

        self.det = FasterRCNNDetector(weights, verifier=verifier, tta="flips")
        self.model_id = self.det.model_id

    def outputs(self, rgb: np.ndarray, camera: CameraModel | None = None) -> tuple[dict, dict]:
        """(Faster R-CNN alone after per-class NMS, the pair) for one RGB frame."""
        return self.det.raw_and_verified(rgb, camera)


def mine(root: Path, miner: Miner, min_score: float, progress: bool = True) -> dict:
    """Write ``false_boxes`` into every record of ``root``'s splits; a summary."""
    import cv2

    from grasp_sim.camera import record_camera

    summary = {"data": str(root), "images": 0, "false_boxes": 0, "images_with_any": 0}
    summary["missed_boxes"] = 0
    for split in ("train", "test"):
        path = root / f"{split}.json"
        if not path.is_file():
            continue
        coco = json.loads(path.read_text())
        anns: dict[int, list[dict]] = {im["id"]: [] for im in coco["images"]}
        for a in coco["annotations"]:
            anns[a["image_id"]].append(a)
        for im in tqdm(coco["images"], desc=f"{root.name}/{split}", disable=not progress):
            bgr = cv2.imread(str(root / im["file_name"]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise FileNotFoundError(f"cannot read {root / im['file_name']}")
            raw, pair = miner.outputs(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), record_camera(im))
            found = false_boxes(raw, pair, _object_boxes(im, anns[im["id"]]), min_score)
            im["false_boxes"] = [[round(float(v), 1) for v in b] for b in found]
            im["missed_boxes"] = missed_boxes(pair, anns[im["id"]])
            summary["missed_boxes"] += len(im["missed_boxes"])
            summary["images"] += 1
            summary["false_boxes"] += len(found)
            summary["images_with_any"] += bool(len(found))
        coco.setdefault("info", {})["false_boxes"] = {"by": miner.model_id, "min_score": min_score}
        path.write_text(json.dumps(coco))
    return summary


def has_mistake(record: dict) -> bool:
    """Whether a mined record holds a false box or a missed object."""
    return bool(record.get("false_boxes")) or bool(record.get("missed_boxes"))


def check_subset_free(out: Path) -> None:
    """FileExistsError if ``out`` already holds a dataset (a subset never overwrites one)."""
    if (out / "train.json").exists():
        raise FileExistsError(f"--subset {out} already holds a dataset; remove it or name another")


def write_subset(roots: list[Path], out: Path) -> dict:
    """A train-only dataset at ``out`` of the mined images of ``roots`` that hold a mistake.

    Every object of those images comes along (the verifier trains on all of them); image
    ids and files are renumbered, the files hard-linked (copied across file systems).
    """
    check_subset_free(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    images, anns, sources = [], [], []
    categories: list = []
    for root in roots:
        for split in ("train", "test"):
            path = root / f"{split}.json"
            if not path.is_file():
                continue
            coco = json.loads(path.read_text())
            categories = coco.get("categories", categories)
            by_image: dict[int, list[dict]] = {}
            for a in coco["annotations"]:
                by_image.setdefault(a["image_id"], []).append(a)
            for im in filter(has_mistake, coco["images"]):
                new_id = len(images)
                name = f"images/{new_id:05d}.png"
                _link(root / im["file_name"], out / name)
                images.append(
                    im | {"id": new_id, "file_name": name, "source": f"{root}/{im['file_name']}"}
                )
                for a in by_image.get(im["id"], []):
                    anns.append(a | {"id": len(anns), "image_id": new_id})
            sources.append(f"{root}/{split}")
    info = {"description": "zgrasp mined subset (train)", "sources": sources}
    coco = {"info": info, "images": images, "annotations": anns, "categories": categories}
    (out / "train.json").write_text(json.dumps(coco))
    summary = {
        "kind": "detection",
        "images": len(images),
        "train": len(images),
        "test": 0,
        "annotations": len(anns),
        "missed_boxes": sum(len(im.get("missed_boxes", [])) for im in images),
        "false_boxes": sum(len(im.get("false_boxes", [])) for im in images),
        "sources": sources,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _link(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def main(argv: list[str] | None = None) -> int:
    """CLI: mine every --data dataset in place; print one JSON summary per dataset."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.mine", description=__doc__.split("\n\n")[1]
    )
    p.add_argument("--data", type=Path, action="append", required=True)
    p.add_argument("--weights", type=Path, required=True, help="the Faster R-CNN checkpoint")
    p.add_argument("--verifier", type=Path, required=True, help="its verifier checkpoint")
    p.add_argument("--min-score", type=float, default=0.3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--subset",
        type=Path,
        default=None,
        help="also write a train-only dataset here of the images that hold a mined mistake",
    )
    args = p.parse_args(argv)
    logging.basicConfig(level="INFO")
    import torch

    torch.set_num_threads(args.threads)
    if not 0.0 < args.min_score <= 1.0:
        p.error("--min-score must be in (0, 1]")
    for d in args.data:
        if not (d / "train.json").is_file() and not (d / "test.json").is_file():
            p.error(f"{d}: no train.json or test.json (make it with python -m grasp_sim.dataset)")
    if args.subset is not None:
        try:  # before the mining, which takes minutes
            check_subset_free(args.subset)
        except FileExistsError as err:
            p.error(str(err))
    miner = Miner(args.weights, args.verifier)
    for d in args.data:
        print(json.dumps(mine(d, miner, args.min_score, not args.no_progress)), flush=True)
    if args.subset is not None:
        print(json.dumps({"subset": str(args.subset)} | write_subset(args.data, args.subset)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
