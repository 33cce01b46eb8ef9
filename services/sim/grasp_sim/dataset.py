"""Datasets as in the paper's section 2.1, generated from seeded sim scenes.

detection: RGB frames (IMAGE_SIZE) from the gripper camera, each with its camera (intrinsics
and pose), and COCO boxes taken from the segmentation render (an occluded object gets its
visible box); the last ``--test`` images are held out (train.json / test.json).
angle: square 50x50 crops of the parallelepiped, RGB and binary, made by grasp_robotics.crops
(the code the live system uses), labelled with its angle in [0, 180) in the image frame.

    python -m grasp_sim.dataset detection --n 2195 --test 200 --seed 0 --out data/det
    python -m grasp_sim.dataset angle --n 2000 --test 200 --seed 0 --out data/angle
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import msgspec
import numpy as np
from tqdm import tqdm

from grasp_robotics.crops import binarize, image_angle_deg, square_crop
from grasp_robotics.kinematics import Scara
from grasp_sim.hard import HARD_CASES, HardView, draw_hard_view, occlusion
from grasp_sim.render import FrameRenderer, mask_box, object_masks
from grasp_sim.shadows import shadow_boxes
from grasp_sim.views import (  # noqa: F401  (re-exported: the dataset's documented names)
    DEFAULT_MAX_DISTRACTORS,
    WIDE_ZOOM,
    DetectionView,
    camera_pose,
    draw_detection_view,
    render_view,
    scene_seed,
    truncations,
)
from grasp_sim.world import MAX_DISTRACTORS, OBJECT_CLASSES, TABLE_TOP_Z, World

CATEGORIES = [
    {"id": i + 1, "name": n, "supercategory": "object"} for i, n in enumerate(OBJECT_CLASSES)
]
CATEGORY_IDS = {c["name"]: c["id"] for c in CATEGORIES}
MIN_VISIBLE_PIXELS = 25  # smaller slivers are not annotated (nor expected to be detected)


def _coco(images: list[dict], anns: list[dict], seed: int, split: str) -> dict:
    return {
        "info": {
            "description": f"zgrasp detection dataset ({split})",
            "seed": seed,
            "date_created": time.strftime("%Y-%m-%d"),
        },
        "images": images,
        "annotations": anns,
        "categories": CATEGORIES,
        "licenses": [],
    }


def _image_record(
    world: World, i: int, view: DetectionView, rgb: np.ndarray, seg: np.ndarray
) -> tuple[dict, list[tuple[str, np.ndarray]]]:
    """The COCO image record of image ``i`` and every visible object's (name, mask)."""
    masks = object_masks(world, seg)
    unknown = [
        list(mask_box(m))
        for name, m in masks.items()
        if name not in CATEGORY_IDS and m.sum() >= MIN_VISIBLE_PIXELS
    ]
    record = {
        "id": i,
        "file_name": f"images/{i:05d}.png",
        "width": rgb.shape[1],
        "height": rgb.shape[0],
        "scene_seed": view.scene.seed,
        "gripper": world.gripper,
        "distractors": len(view.scene.distractors),
        "unknown_boxes": unknown,
        # the camera's height above the table (m): with it a box's size in pixels is a size in
        # metres, which a crop scaled to a fixed size hides (a cylinder from above is a disc)
        "camera_height": round(float(world.camera_pose()[0][2]) - TABLE_TOP_Z, 5),
        # the whole camera (intrinsics and pose): the detector reads the focal length from it
        # as the service does from DetectRequest.camera (older records: camera.record_camera)
        "camera": msgspec.to_builtins(world.camera_model(rgb.shape[1], rgb.shape[0])),
    }
    return record, list(masks.items())


def _annotations(
    world: World, renderer: FrameRenderer, i: int, masks, size: int, first_id: int
) -> list[dict]:
    """COCO annotations of the class objects with at least MIN_VISIBLE_PIXELS in view."""
    trunc = truncations(world, renderer, [o for o, _ in masks if o in CATEGORY_IDS], size)
    anns = []
    for obj, mask in masks:
        area = int(mask.sum())
        if obj not in CATEGORY_IDS or area < MIN_VISIBLE_PIXELS:
            continue
        x1, y1, x2, y2 = mask_box(mask)
        anns.append(
            {
                "id": first_id + len(anns),
                "image_id": i,
                "category_id": CATEGORY_IDS[obj],
                "bbox": [x1, y1, x2 - x1, y2 - y1],
                "area": float(area),
                "iscrowd": 0,
                "truncation": trunc[obj],
            }
        )
    return anns


def _hard_case(scene: int, hard_p: float, cases: tuple[str, ...]) -> str | None:
    """Whether image of scene seed ``scene`` is a hard case, and which (its own generator)."""
    if hard_p <= 0 or not cases:
        return None
    rng = np.random.default_rng([scene, 1515])
    if rng.random() >= hard_p:
        return None
    return cases[int(rng.integers(len(cases)))]


def _mark_subject(
    world: World, renderer: FrameRenderer, hard: HardView, record: dict, anns: list[dict]
) -> None:
    """Tag a hard-case image's record and its subject's annotation (if it is annotated)."""
    record["hard_case"], record["subject"] = hard.case, hard.subject
    cid = CATEGORY_IDS[hard.subject]
    for a in anns:
        if a["category_id"] == cid:
            a["subject"] = True
            if hard.case == "occluded" and hard.occluder:
                a["occlusion"] = occlusion(world, renderer, hard.subject, hard.occluder)
    record["subject_annotated"] = any(a.get("subject") for a in anns)


def make_detection(
    n: int,
    test: int,
    seed: int,
    out: Path,
    distractor_p: float = 0.3,
    progress: bool = True,
    max_distractors: int = DEFAULT_MAX_DISTRACTORS,
    hard_p: float = 0.0,
    hard_cases: tuple[str, ...] = HARD_CASES,
) -> dict:
    """Write ``n`` images with COCO annotations; the last ``test`` form test.json.

    With probability ``hard_p`` an image is one of ``hard_cases`` (grasp_sim.hard) instead;
    its record says which (``hard_case``) and about which object (``subject``), and that
    object's annotation carries ``subject: true`` (and ``occlusion`` in the occluded case).

    Each annotation also carries ``truncation`` (the fraction of the object outside the
    frame, see truncations()); each image record carries ``unknown_boxes``, the visible boxes
    of its unknown distractor objects (hard negatives for training, false-positive bait),
    and ``shadow_boxes``, boxes on cast shadows where no object is (grasp_sim.shadows.shadow_boxes:
    the verifier's background bait, since the gripper's shadow was taken for objects).
    """
    if not 0 <= test <= n:
        raise ValueError(f"--test must be in 0..{n}, got {test}")
    if not 1 <= max_distractors <= MAX_DISTRACTORS:
        raise ValueError(f"--max-distractors must be in 1..{MAX_DISTRACTORS}")
    (out / "images").mkdir(parents=True, exist_ok=True)
    world = World()
    world.reset(0)
    renderer = FrameRenderer(world)
    splits: dict[str, tuple[list, list]] = {"train": ([], []), "test": ([], [])}
    ann_id = 0
    t0 = time.monotonic()
    hard_count = dict.fromkeys(hard_cases, 0)
    for i in tqdm(range(n), desc="detection", unit="img", disable=not progress):
        s = scene_seed(seed, i)
        case = _hard_case(s, hard_p, hard_cases)
        hard = draw_hard_view(world, renderer, s, case) if case else None
        view = hard.view if hard else draw_detection_view(world, s, distractor_p, max_distractors)
        world.apply(view.scene)
        rgb, seg = render_view(world, renderer, view.arm_q)
        record, masks = _image_record(world, i, view, rgb, seg)
        shadow_rng = np.random.default_rng([s, 1516])
        record["shadow_boxes"] = shadow_boxes(world, renderer, rgb, seg, shadow_rng)
        cv2.imwrite(str(out / record["file_name"]), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        imgs, anns = splits["test" if i >= n - test else "train"]
        imgs.append(record)
        new = _annotations(world, renderer, i, masks, rgb.shape[0], ann_id + 1)
        if hard:
            hard_count[hard.case] += 1
            _mark_subject(world, renderer, hard, record, new)
        ann_id += len(new)
        anns += new
    renderer.close()
    for split, (imgs, anns) in splits.items():
        with open(out / f"{split}.json", "w") as f:
            json.dump(_coco(imgs, anns, seed, split), f)
    summary = {
        "kind": "detection",
        "images": n,
        "train": n - test,
        "test": test,
        "annotations": ann_id,
        "seed": seed,
        "distractor_p": distractor_p,
        "max_distractors": max_distractors,
        "hard_p": hard_p,
        "hard_cases": hard_count,
        "seconds": round(time.monotonic() - t0, 1),
        "out": str(out),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def make_angle(n: int, test: int, seed: int, out: Path, progress: bool = True) -> dict:
    """Write ``n`` RGB and binary 50x50 crops of the parallelepiped with angle labels."""
    if not 0 <= test <= n:
        raise ValueError(f"--test must be in 0..{n}, got {test}")
    for sub in ("rgb", "binary"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    world = World()
    world.reset(0)
    kin = Scara.from_description(world.description())
    renderer = FrameRenderer(world)
    rows = []
    t0 = time.monotonic()
    bar = tqdm(total=n, desc="angle", unit="crop", disable=not progress)
    attempt = 0
    while len(rows) < n:
        s = scene_seed(seed, attempt)
        attempt += 1
        rng = np.random.default_rng(s)
        world.reset(s, objects=list(OBJECT_CLASSES))
        rgb, seg = render_view(world, renderer, camera_pose(world, kin, rng, (0.15, 0.40), 0.06))
        mask = object_masks(world, seg).get("parallelepiped")
        if mask is None or mask.sum() < 150:
            continue
        box = mask_box(mask)
        h, w = mask.shape
        if box[0] <= 0 or box[1] <= 0 or box[2] >= w or box[3] >= h:
            continue  # cut by the image edge: its visible shape does not show its angle
        obj = next(o for o in world.object_states() if o.name == "parallelepiped")
        _, cam_rot = world.camera_pose()
        angle = image_angle_deg(np.array([np.cos(obj.yaw), np.sin(obj.yaw), 0.0]), cam_rot)
        crop = square_crop(rgb, box)
        i = len(rows)
        name = f"{i:05d}.png"
        cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / "binary" / name), binarize(crop))
        rows.append(
            {
                "file": name,
                "angle_deg": round(angle, 4),
                "scene_seed": s,
                "split": "test" if i >= n - test else "train",
                "box": [round(v, 1) for v in box],
            }
        )
        bar.update(1)
    bar.close()
    renderer.close()
    with open(out / "labels.json", "w") as f:
        json.dump({"seed": seed, "size": 50, "crops": rows}, f)
    summary = {
        "kind": "angle",
        "crops": n,
        "train": n - test,
        "test": test,
        "seed": seed,
        "scenes_tried": attempt,
        "seconds": round(time.monotonic() - t0, 1),
        "out": str(out),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    """CLI: generate one dataset and print a JSON summary."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_sim.dataset", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("kind", choices=["detection", "angle"])
    p.add_argument(
        "--n", type=int, required=True, help="number of images (detection) or crops (angle)"
    )
    p.add_argument(
        "--test", type=int, default=0, help="how many of them are held out (the last ones)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument(
        "--distractor-p",
        type=float,
        default=0.3,
        help="detection: fraction of scenes with unknown distractor objects",
    )
    p.add_argument(
        "--max-distractors",
        type=int,
        default=DEFAULT_MAX_DISTRACTORS,
        help=f"detection: at most this many distractors in a scene that has them "
        f"(1..{MAX_DISTRACTORS})",
    )
    p.add_argument(
        "--hard-p",
        type=float,
        default=0.0,
        help="detection: fraction of images that are hard cases (grasp_sim.hard)",
    )
    p.add_argument(
        "--hard-cases",
        default=",".join(HARD_CASES),
        help=f"detection: comma-separated hard cases to draw from ({', '.join(HARD_CASES)})",
    )
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    cases = tuple(c for c in args.hard_cases.split(",") if c)
    bad = [c for c in cases if c not in HARD_CASES]
    if bad or not 0 <= args.hard_p <= 1:
        p.error(f"--hard-cases must come from {HARD_CASES} and --hard-p lie in [0, 1]; got {bad}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        if args.kind == "detection":
            summary = make_detection(
                args.n,
                args.test,
                args.seed,
                args.out,
                args.distractor_p,
                progress=not args.no_progress,
                max_distractors=args.max_distractors,
                hard_p=args.hard_p,
                hard_cases=cases,
            )
        else:
            summary = make_angle(
                args.n, args.test, args.seed, args.out, progress=not args.no_progress
            )
    except ValueError as err:
        p.error(str(err))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
