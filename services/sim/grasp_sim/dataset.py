"""Datasets as in the paper's section 2.1, generated from seeded sim scenes.

detection: RGB 224x224 frames from the gripper camera with COCO boxes taken from the
segmentation render (an occluded object gets its visible box); the last ``--test`` images
are held out (train.json / test.json).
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
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from grasp_robotics.crops import binarize, image_angle_deg, square_crop
from grasp_robotics.kinematics import Scara
from grasp_sim.render import FrameRenderer, mask_box, object_masks
from grasp_sim.scene import SceneSpec
from grasp_sim.world import MAX_DISTRACTORS, OBJECT_CLASSES, World

CATEGORIES = [
    {"id": i + 1, "name": n, "supercategory": "object"} for i, n in enumerate(OBJECT_CLASSES)
]
CATEGORY_IDS = {c["name"]: c["id"] for c in CATEGORIES}
MIN_VISIBLE_PIXELS = 25  # smaller slivers are not annotated (nor expected to be detected)
WIDE_ZOOM = 2  # the truncation render sees twice the frame's field of view
DEFAULT_MAX_DISTRACTORS = 2  # also what datasets whose summary.json does not say it used


def truncations(
    world: World, renderer: FrameRenderer, names: list[str], size: int
) -> dict[str, float]:
    """Fraction of each named object that lies outside the frame (0 = fully in view).

    From a segmentation render with twice the field of view (render_segmentation_wide): the
    frame is its central half. Occlusion by other objects is the same in both, so the ratio
    measures only the cut by the image border. An object seen only in the frame (tiny in the
    wide render) gets 0.
    """
    seg = renderer.render_segmentation_wide(world, WIDE_ZOOM)
    masks = object_masks(world, seg)
    lo = (size - size // WIDE_ZOOM) // 2
    hi = lo + size // WIDE_ZOOM
    out = {}
    for n in names:
        m = masks.get(n)
        total = int(m.sum()) if m is not None else 0
        if total == 0:
            out[n] = 0.0
            continue
        inside = int(m[lo:hi, lo:hi].sum())
        out[n] = round(1.0 - inside / total, 4)
    return out


def scene_seed(seed: int, index: int) -> int:
    """The scene seed of image ``index`` of a dataset made with ``seed`` (stable, documented)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def camera_pose(
    world: World, kin: Scara, rng: np.random.Generator, height: tuple[float, float], spread: float
) -> np.ndarray:
    """An arm pose near the observation pose: TCP moved by up to ``spread`` m, new height, yaw."""
    x0, y0, _, _ = kin.fk(world.observation_pose())
    for _ in range(20):
        x = x0 + rng.uniform(-spread, spread)
        y = y0 + rng.uniform(-spread, spread)
        z = rng.uniform(*height)
        yaw = rng.uniform(-np.pi, np.pi)
        try:
            return kin.ik(x, y, z, yaw)
        except ValueError:
            continue
    return world.observation_pose()


def render_view(
    world: World, renderer: FrameRenderer, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Put the arm at ``q`` and render RGB and segmentation."""
    world.teleport_arm(q)
    g = renderer.snapshot(world, segmentation=True)
    return renderer.render(g), renderer.render_segmentation(g)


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


@dataclass(frozen=True)
class DetectionView:
    """One detection image before rendering: its scene and the arm pose it is seen from."""

    scene: SceneSpec
    arm_q: np.ndarray


def draw_detection_view(
    world: World,
    seed: int,
    distractor_p: float = 0.3,
    max_distractors: int = DEFAULT_MAX_DISTRACTORS,
    distractors: int | None = None,
) -> DetectionView:
    """The scene and camera pose of the detection image whose scene seed is ``seed``.

    A pure function of its arguments: which classes are present (each with p 0.85, at least
    one), how many distractors (with p ``distractor_p``, 1..``max_distractors``) and the camera
    pose come from ``default_rng(seed)``; the scene itself is scene.draw_scene(seed, ...),
    with its own generator. ``distractors``, when a dataset record already gives the count,
    is used instead of the drawn one; every draw is still made, so the rest is the same.
    """
    rng = np.random.default_rng(seed)
    present = [c for c in OBJECT_CLASSES if rng.random() < 0.85] or [
        str(rng.choice(OBJECT_CLASSES))
    ]
    if distractors is None:
        k = int(rng.integers(1, max_distractors + 1)) if rng.random() < distractor_p else 0
    else:
        k = int(distractors)
        rng.random()  # the draw that decides whether the scene has distractors
        if k:
            rng.integers(1, max_distractors + 1)  # the draw of their count
    scene = world.draw(seed, objects=present, distractors=k)
    q = camera_pose(world, world.kinematics(), rng, (0.22, 0.40), 0.04)
    return DetectionView(scene=scene, arm_q=q)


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


def make_detection(
    n: int,
    test: int,
    seed: int,
    out: Path,
    distractor_p: float = 0.3,
    progress: bool = True,
    max_distractors: int = DEFAULT_MAX_DISTRACTORS,
) -> dict:
    """Write ``n`` images with COCO annotations; the last ``test`` form test.json.

    Each annotation also carries ``truncation`` (the fraction of the object outside the
    frame, see truncations()); each image record carries ``unknown_boxes``, the visible boxes
    of its unknown distractor objects (hard negatives for training, false-positive bait).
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
    for i in tqdm(range(n), desc="detection", unit="img", disable=not progress):
        view = draw_detection_view(world, scene_seed(seed, i), distractor_p, max_distractors)
        world.apply(view.scene)
        rgb, seg = render_view(world, renderer, view.arm_q)
        record, masks = _image_record(world, i, view, rgb, seg)
        cv2.imwrite(str(out / record["file_name"]), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        imgs, anns = splits["test" if i >= n - test else "train"]
        imgs.append(record)
        new = _annotations(world, renderer, i, masks, rgb.shape[0], ann_id + 1)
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
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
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
