import json
import os

import cv2
import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from grasp_robotics.crops import angle_error_deg, binarize, image_angle_deg, square_crop  # noqa: E402
from grasp_sim.dataset import make_angle, make_detection, scene_seed  # noqa: E402


def test_detection_dataset_is_valid_coco(tmp_path):
    from pycocotools.coco import COCO

    summary = make_detection(8, 3, seed=5, out=tmp_path, progress=False)
    assert summary["train"] == 5 and summary["test"] == 3
    for split, n in (("train", 5), ("test", 3)):
        coco = COCO(str(tmp_path / f"{split}.json"))
        assert len(coco.getImgIds()) == n
        assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {
            "cylinder",
            "parallelepiped",
            "toroid",
        }
        for ann in coco.loadAnns(coco.getAnnIds()):
            x, y, w, h = ann["bbox"]
            assert x >= 0 and y >= 0 and x + w <= 224 and y + h <= 224 and w > 0 and h > 0
    train = json.loads((tmp_path / "train.json").read_text())
    assert len(train["annotations"]) >= 5  # most images show most objects
    img = cv2.imread(str(tmp_path / train["images"][0]["file_name"]))
    assert img.shape == (224, 224, 3)


def test_detection_records_truncation_and_unknown_boxes(tmp_path):
    """Objects inside the frame have truncation 0; ones the border cuts get the cut fraction."""
    make_detection(40, 0, seed=7, out=tmp_path, progress=False, distractor_p=1.0)
    train = json.loads((tmp_path / "train.json").read_text())
    inside, cut = [], []
    for a in train["annotations"]:
        x, y, w, h = a["bbox"]
        on_border = x <= 0 or y <= 0 or x + w >= 224 or y + h >= 224
        (cut if on_border else inside).append(a["truncation"])
    assert inside and max(inside) < 0.02  # well inside: nothing outside the frame
    assert cut and max(cut) > 0.5 and np.mean(cut) > 0.1  # border objects lose a share
    assert all(0.0 <= t <= 1.0 for t in inside + cut)
    unknown = [b for im in train["images"] for b in im["unknown_boxes"]]
    assert len(unknown) >= 40  # every scene holds one or two distractors, most are in view
    for x1, y1, x2, y2 in unknown:
        assert 0 <= x1 < x2 <= 224 and 0 <= y1 < y2 <= 224


def test_detection_records_the_camera_height_of_each_view(tmp_path):
    """camera_height is the camera's height above the table for the pose the image was seen from."""
    from grasp_sim.views import draw_detection_view
    from grasp_sim.world import TABLE_TOP_Z, World

    make_detection(6, 0, seed=13, out=tmp_path, progress=False, hard_p=0.5)
    records = json.loads((tmp_path / "train.json").read_text())["images"]
    world = World()
    world.reset(0)
    plain = [r for r in records if not r.get("hard_case")]
    assert plain and len(plain) < len(records)  # both kinds are checked below
    for r in records:
        assert 0.2 < r["camera_height"] < 0.6, r  # the arm's camera heights over the table
    for r in plain:
        view = draw_detection_view(world, r["scene_seed"], distractors=r["distractors"])
        world.teleport_arm(view.arm_q)
        z = float(world.camera_pose()[0][2]) - TABLE_TOP_Z
        assert r["camera_height"] == pytest.approx(z, abs=1e-4)


def test_detection_records_the_camera_and_older_records_get_the_same_intrinsics(tmp_path):
    """Each image records its whole camera (as a Frame carries it); a record made before
    (camera_height only) gets the same focal length from the one pinhole function, which
    agrees with the MJCF's field of view: half the frame spans tan(fovy / 2) at unit depth."""
    import math

    from grasp_bus.messages import Image as BusImage
    from grasp_bus.messages import camera_height, check_camera_for
    from grasp_sim.camera import gripper_fovy_deg, record_camera

    make_detection(3, 0, seed=13, out=tmp_path, progress=False)
    records = json.loads((tmp_path / "train.json").read_text())["images"]
    for r in records:
        cam = record_camera(r)
        assert (cam.width, cam.height) == (r["width"], r["height"]) == (224, 224)
        assert camera_height(cam) == pytest.approx(r["camera_height"], abs=1e-4)
        check_camera_for(cam, BusImage(width=224, height=224, encoding="rgb8", data=b""))
        old = record_camera({k: v for k, v in r.items() if k != "camera"})
        assert old.fx == pytest.approx(cam.fx) and old.fy == pytest.approx(cam.fy)
        assert camera_height(old) == pytest.approx(r["camera_height"])
        assert 112 / cam.fy == pytest.approx(math.tan(math.radians(gripper_fovy_deg()) / 2))
    assert gripper_fovy_deg() == 58.0  # the MJCF's (assets/gripper_*.xml)
    assert record_camera({"width": 224, "height": 224}) is None


def test_detection_dataset_is_reproducible(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    make_detection(3, 1, seed=9, out=a, progress=False)
    make_detection(3, 1, seed=9, out=b, progress=False)
    for name in ("images/00000.png", "images/00002.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    ja, jb = json.loads((a / "train.json").read_text()), json.loads((b / "train.json").read_text())
    assert ja["annotations"] == jb["annotations"]


def test_angle_dataset_crops_and_labels(tmp_path):
    make_angle(6, 2, seed=3, out=tmp_path, progress=False)
    labels = json.loads((tmp_path / "labels.json").read_text())["crops"]
    assert len(labels) == 6 and [r["split"] for r in labels].count("test") == 2
    for r in labels:
        assert 0 <= r["angle_deg"] < 180
        rgb = cv2.imread(str(tmp_path / "rgb" / r["file"]))
        binary = cv2.imread(str(tmp_path / "binary" / r["file"]), cv2.IMREAD_GRAYSCALE)
        assert rgb.shape == (50, 50, 3) and binary.shape == (50, 50)
        assert set(np.unique(binary)) <= {0, 255} and 0.05 < (binary > 0).mean() < 0.9


def test_crop_helpers():
    img = np.zeros((100, 100, 3), np.uint8)
    img[40:60, 20:80] = 200
    crop = square_crop(img, (20, 40, 80, 60))
    assert crop.shape == (50, 50, 3)
    b = binarize(crop)
    assert b[25, 25] == 255 and b[2, 25] == 0
    edge = square_crop(img, (0, 0, 10, 30))  # partly outside the image: padded, not failing
    assert edge.shape == (50, 50, 3)
    # a camera looking straight down with image-up = world +y: world x is 0 deg, world y 90 deg
    r = np.eye(3)
    assert image_angle_deg(np.array([1.0, 0, 0]), r) == 0.0
    assert image_angle_deg(np.array([0, 1.0, 0]), r) == 90.0
    assert image_angle_deg(np.array([-1.0, -1.0, 0]), r) == 45.0
    assert angle_error_deg(179.0, 1.0) == -2.0 and angle_error_deg(1.0, 179.0) == 2.0


def test_scene_seeds_are_stable_and_distinct():
    assert scene_seed(0, 0) == scene_seed(0, 0)
    assert len({scene_seed(0, i) for i in range(100)}) == 100


def test_detection_views_rebuild_the_dataset(tmp_path):
    """draw_detection_view gives each image's scene and camera back (what datasets replay)."""
    from grasp_sim.dataset import draw_detection_view, render_view
    from grasp_sim.render import FrameRenderer
    from grasp_sim.world import World

    summary = make_detection(
        6, 0, seed=11, out=tmp_path, progress=False, distractor_p=0.7, max_distractors=5
    )
    assert (summary["distractor_p"], summary["max_distractors"]) == (0.7, 5)
    images = json.loads((tmp_path / "train.json").read_text())["images"]
    assert max(im["distractors"] for im in images) > 2
    world = World()
    renderer = FrameRenderer(world)
    try:
        for im in images:
            view = draw_detection_view(world, im["scene_seed"], 0.7, 5)
            assert view.scene.seed == im["scene_seed"] and view.scene.gripper == im["gripper"]
            assert len(view.scene.distractors) == im["distractors"]
            known = draw_detection_view(world, im["scene_seed"], 0.0, 5, im["distractors"])
            assert known.scene == view.scene and np.array_equal(known.arm_q, view.arm_q)
            world.apply(view.scene)
            rgb, _ = render_view(world, renderer, view.arm_q)
            stored = cv2.cvtColor(cv2.imread(str(tmp_path / im["file_name"])), cv2.COLOR_BGR2RGB)
            assert np.array_equal(stored, rgb)
    finally:
        renderer.close()


def test_detector_distractor_boxes_match_the_dataset(tmp_path):
    """grasp_detector_train.data re-renders the scenes and finds the boxes the dataset recorded."""
    data = pytest.importorskip("grasp_detector_train.data")
    make_detection(5, 1, seed=4, out=tmp_path, progress=False, distractor_p=1.0, max_distractors=4)
    res = data.distractor_boxes(tmp_path, progress=False)
    assert res["max_mean_abs_diff"] == 0.0
    records = [
        im
        for split in ("train", "test")
        for im in json.loads((tmp_path / f"{split}.json").read_text())["images"]
    ]
    assert {str(im["id"]): im["unknown_boxes"] for im in records} == res["boxes"]
