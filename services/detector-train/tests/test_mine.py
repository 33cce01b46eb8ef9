"""Mining a pair's false positives: what counts as one, and the records it writes."""

import json

import numpy as np
import pytest

from grasp_detector.boxes import iou
from grasp_detector_train.engine import load_split
from grasp_detector_train.mine import MAX_IOU, false_boxes, main, missed_boxes


def _out(boxes, scores):
    return {"boxes": np.array(boxes, np.float32).reshape(-1, 4), "scores": np.array(scores)}


def test_false_boxes_keep_free_confident_boxes_once():
    objects = np.array([[50, 50, 90, 90]], np.float32)
    raw = _out([[50, 50, 90, 90], [120, 120, 150, 150], [10, 10, 30, 30]], [0.9, 0.6, 0.2])
    pair = _out([[121, 121, 150, 151], [160, 10, 200, 40], [52, 50, 90, 92]], [0.8, 0.35, 0.7])
    got = false_boxes(raw, pair, objects, min_score=0.3)
    # the object is no false positive; the two near-equal boxes are one; 0.2 is too low
    assert len(got) == 2
    assert (
        iou(got, np.array([[121, 121, 150, 151], [160, 10, 200, 40]], np.float32)).max(1).min()
        > 0.9
    )
    assert false_boxes(raw, pair, objects, min_score=0.95).shape == (0, 4)


def test_missed_boxes_are_the_objects_not_found_with_their_label():
    anns = [
        {"bbox": [10, 10, 30, 30], "category_id": 1, "truncation": 0.0},  # found
        {"bbox": [100, 100, 40, 40], "category_id": 2, "truncation": 0.1},  # found as a torus
        {"bbox": [150, 10, 20, 20], "category_id": 3, "truncation": 0.2},  # found at 0.4
        {"bbox": [0, 150, 10, 20], "category_id": 1, "truncation": 0.9},  # too cut to count
    ]
    pair = _out([[10, 10, 40, 40], [100, 100, 140, 140], [150, 10, 170, 30]], [0.9, 0.9, 0.4])
    pair["labels"] = np.array([1, 3, 3])
    assert missed_boxes(pair, anns) == [
        [100.0, 100.0, 140.0, 140.0, 2],
        [150.0, 10.0, 170.0, 30.0, 3],
    ]


def test_mine_writes_false_boxes_clear_of_every_object(tmp_path, capsys):
    from grasp_detector.model import DEFAULT_WEIGHTS
    from grasp_detector.verifier import DEFAULT_VERIFIER
    from grasp_sim.dataset import make_detection

    make_detection(8, 2, seed=45, out=tmp_path, distractor_p=1.0, progress=False)
    sub = tmp_path / "mined"
    rc = main(["--data", str(tmp_path), "--weights", str(DEFAULT_WEIGHTS), "--verifier",
               str(DEFAULT_VERIFIER), "--min-score", "0.05", "--threads", "1", "--no-progress",
               "--subset", str(sub)])  # fmt: skip
    assert rc == 0
    summary, subset = (json.loads(line) for line in capsys.readouterr().out.strip().splitlines())
    assert summary["images"] == 8
    n = 0
    for split in ("train", "test"):
        coco = json.loads((tmp_path / f"{split}.json").read_text())
        assert coco["info"]["false_boxes"]["by"].endswith("+flips")
        for im in coco["images"]:
            assert all(len(m) == 5 and m[4] in (1, 2, 3) for m in im["missed_boxes"])
            fb = np.array(im["false_boxes"], np.float32).reshape(-1, 4)
            n += len(fb)
            objs = [a["bbox"] for a in coco["annotations"] if a["image_id"] == im["id"]]
            objs = np.array(objs, np.float32).reshape(-1, 4)
            objs[:, 2:] += objs[:, :2]
            objs = np.concatenate([objs, np.array(im["unknown_boxes"], np.float32).reshape(-1, 4)])
            if len(fb) and len(objs):
                assert iou(fb, objs).max() < MAX_IOU
    assert n == summary["false_boxes"] > 0  # at 0.05 the Faster R-CNN alone leaves some
    # the subset: exactly the images with a mistake, every object of theirs, loadable
    with_any = [
        im
        for split in ("train", "test")
        for im in json.loads((tmp_path / f"{split}.json").read_text())["images"]
        if im["false_boxes"] or im["missed_boxes"]
    ]
    assert 0 < subset["images"] == len(with_any) < 10
    assert subset["false_boxes"] == n
    data = load_split(sub, "train")
    assert len(data) == len(with_any)
    for rec, src, boxes in zip(data.records, with_any, data.boxes, strict=True):
        assert rec["false_boxes"] == src["false_boxes"] and rec["source"].endswith(src["file_name"])
        assert len(boxes) == sum(1 for a in _annotations(tmp_path, src))
    with pytest.raises(SystemExit):  # a folder that already holds a dataset is refused
        main(
            [
                "--data",
                str(tmp_path),
                "--weights",
                "w.pt",
                "--verifier",
                "v.pt",
                "--subset",
                str(sub),
            ]
        )


def _annotations(root, image):
    """The annotations of one mined image, from whichever split holds it."""
    for split in ("train", "test"):
        coco = json.loads((root / f"{split}.json").read_text())
        if any(im["file_name"] == image["file_name"] for im in coco["images"]):
            return [a for a in coco["annotations"] if a["image_id"] == image["id"]]
    return []


def test_mine_refuses_a_folder_without_a_dataset(tmp_path):
    with pytest.raises(SystemExit):
        main(["--data", str(tmp_path), "--weights", "w.pt", "--verifier", "v.pt"])
