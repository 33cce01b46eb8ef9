r"""Boxes of the unknown distractor objects of a grasp_sim detection dataset, for training.

    python -m grasp_detector_train.data distractors --data data/detection

The datasets annotate only the three classes. To teach the detector that the unknown objects
are background (hard negatives: see model.DetectorRoIHeads), this re-renders every scene of
a dataset from its seeds, exactly as grasp_sim.dataset made it, and writes the visible boxes
of the distractors to ``DIR/distractors.json``. It checks each re-rendered image against the
stored PNG and refuses a dataset whose scenes do not reproduce (a changed sim).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

MAX_MEAN_ABS_DIFF = 1.0  # grey levels: a re-render matches its PNG (PNG is lossless)


def distractor_boxes(root: Path, progress: bool = True, limit: int | None = None) -> dict:
    """Re-render ``root``'s scenes; return {"boxes": {image_id: [[x1, y1, x2, y2], ...]}}."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from grasp_sim.dataset import (
        DEFAULT_MAX_DISTRACTORS,
        MIN_VISIBLE_PIXELS,
        draw_detection_view,
        render_view,
        scene_seed,
    )
    from grasp_sim.render import FrameRenderer, mask_box, object_masks
    from grasp_sim.world import OBJECT_CLASSES, World

    summary = json.loads((root / "summary.json").read_text())
    seed, n = summary["seed"], summary["images"]
    max_distractors = summary.get("max_distractors", DEFAULT_MAX_DISTRACTORS)
    n = min(n, limit) if limit else n
    records = {}
    for split in ("train", "test"):
        path = root / f"{split}.json"
        if path.is_file():
            records |= {im["id"]: im for im in json.loads(path.read_text())["images"]}
    world = World()
    world.reset(0)
    renderer = FrameRenderer(world)
    out: dict[str, list] = {}
    worst = 0.0
    try:
        for i in tqdm(range(n), desc="distractors", unit="img", disable=not progress):
            rec = records[i]
            s = scene_seed(seed, i)
            if s != rec["scene_seed"]:
                raise ValueError(f"{root}: image {i} has scene seed {rec['scene_seed']}, not {s}")
            # the dataset's own draw of the scene and camera, with the count it recorded
            view = draw_detection_view(
                world, s, max_distractors=max_distractors, distractors=rec["distractors"]
            )
            world.apply(view.scene)
            rgb, seg = render_view(world, renderer, view.arm_q)
            stored = cv2.cvtColor(cv2.imread(str(root / rec["file_name"])), cv2.COLOR_BGR2RGB)
            diff = float(np.abs(stored.astype(int) - rgb.astype(int)).mean())
            worst = max(worst, diff)
            if diff > MAX_MEAN_ABS_DIFF:
                raise ValueError(
                    f"{root}: image {i} does not reproduce (mean |diff| {diff:.2f}); the sim "
                    "changed since the dataset was made: regenerate it"
                )
            out[str(i)] = [
                list(mask_box(m))
                for name, m in object_masks(world, seg).items()
                if name not in OBJECT_CLASSES and m.sum() >= MIN_VISIBLE_PIXELS
            ]
    finally:
        renderer.close()
    return {"seed": seed, "images": n, "max_mean_abs_diff": round(worst, 3), "boxes": out}


def main(argv: list[str] | None = None) -> int:
    """CLI: write DIR/distractors.json for each --data folder."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.data", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("what", choices=["distractors"])
    p.add_argument("--data", type=Path, action="append", required=True)
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    for root in args.data:
        res = distractor_boxes(root, progress=not args.no_progress)
        (root / "distractors.json").write_text(json.dumps(res))
        n = sum(len(v) for v in res["boxes"].values())
        print(
            json.dumps(
                {
                    "data": str(root),
                    "distractor_boxes": n,
                    "max_mean_abs_diff": res["max_mean_abs_diff"],
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
