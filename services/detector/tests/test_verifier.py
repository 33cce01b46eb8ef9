"""The crop verifier: crop geometry, training on sim data, checkpoints, rescoring."""

import argparse
from pathlib import Path

import numpy as np
import pytest
import torch

from grasp_detector.checkpoint import CheckpointError, load_verifier, save_verifier
from grasp_detector.verifier import CROP, DEFAULT_VERIFIER, LABELS, VerifierNet, crop_boxes, rescore
from grasp_detector_train.engine import DetectionSet, NonFiniteLoss
from grasp_detector_train.verifier_train import fit, sample_image


def test_crop_is_centred_and_black_beyond_the_frame():
    img = np.full((224, 224, 3), 200, np.uint8)
    img[100:124, 100:124] = (255, 0, 0)
    (c,) = crop_boxes(img, np.array([[100, 100, 124, 124]]))
    assert c.shape == (CROP, CROP, 3)
    mid = CROP // 2
    assert tuple(c[mid, mid]) == (255, 0, 0) and tuple(c[1, 1]) == (200, 200, 200)
    (edge,) = crop_boxes(img, np.array([[0, 0, 20, 20]]))  # centred on the corner
    assert edge[0, 0].sum() == 0 and edge[-1, -1].sum() > 0


def test_training_samples_skip_truncated_objects_and_label_unknowns():
    rng = np.random.default_rng(0)
    img = np.zeros((224, 224, 3), np.uint8)
    boxes = np.array([[50, 50, 80, 80], [0, 0, 10, 30]], np.float32)
    crops, labels, geom = sample_image(
        img, boxes, np.array([1, 2]), np.array([0.0, 0.9]), np.array([[150, 150, 180, 180.0]]), rng
    )
    assert len(crops) == len(labels) == len(geom) and geom.shape[1] == 4
    assert 1 in labels and 2 not in labels  # the 90 %-cut parallelepiped is left out
    assert (labels == LABELS.index("unknown")).sum() == 1
    assert (labels == 0).sum() >= 1  # background boxes


def test_shadow_boxes_join_as_background_and_change_nothing_without_them():
    img = np.zeros((224, 224, 3), np.uint8)
    boxes = np.array([[50, 50, 80, 80]], np.float32)
    args = (img, boxes, np.array([1]), np.array([0.0]), np.zeros((0, 4), np.float32))
    plain = sample_image(*args, np.random.default_rng(3))
    none = sample_image(*args, np.random.default_rng(3), bait=np.zeros((0, 4), np.float32))
    for a, b in zip(plain, none, strict=True):  # old datasets sample exactly as before
        np.testing.assert_array_equal(a, b)
    shadow = np.array([[150, 150, 190, 180], [55, 55, 85, 85]], np.float32)  # 2nd: on the object
    _, labels, geom = sample_image(*args, np.random.default_rng(3), bait=shadow)
    centre = np.array([170, 165]) / 112 - 1  # box_geometry's units: half frames from the middle
    near = np.linalg.norm(geom[:, :2] - centre, axis=1) < 0.1
    assert near.sum() == 1 and labels[near][0] == 0  # the free shadow is a background crop


def test_mined_false_boxes_join_an_epoch_as_background():
    from grasp_detector_train.verifier_train import MINED_REPEATS, build_epoch

    img = np.zeros((224, 224, 3), np.uint8)
    rec = {"false_boxes": [[150.0, 150.0, 190.0, 180.0]]}
    data = DetectionSet(
        [img], [np.array([[50, 50, 80, 80]], np.float32)], [np.array([1])], [0], [rec], {},
        Path("."), [np.zeros((0, 4), np.float32)], [np.zeros(1, np.float32)],
    )  # fmt: skip
    _, labels, geom = build_epoch(data, np.random.default_rng(0))
    near = np.linalg.norm(geom[:, :2] - (np.array([170, 165]) / 112 - 1), axis=1) < 0.1
    assert near.sum() == MINED_REPEATS and (labels[near] == 0).all()  # each, jittered
    rec["missed_boxes"] = [[50.0, 50.0, 80.0, 80.0, 1]]  # the cylinder, missed: more crops
    _, labels, geom = build_epoch(data, np.random.default_rng(0))
    on = np.linalg.norm(geom[:, :2] - (np.array([65, 65]) / 112 - 1), axis=1) < 0.1
    assert on.sum() == 1 + MINED_REPEATS and (labels[on] == 1).all()
    rec.clear()  # without the field, no crop lands there
    _, _, geom = build_epoch(data, np.random.default_rng(0))
    assert (
        np.linalg.norm(geom[:, :2] - (np.array([170, 165]) / 112 - 1), axis=1) < 0.02
    ).sum() == 0


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    net = VerifierNet((8, 16, 16))
    path = tmp_path / "v.pt"
    model_id = save_verifier(net, path, {"widths": [8, 16, 16]})
    v = load_verifier(path)
    assert v.model_id == model_id and model_id.startswith("verifier-")
    x = torch.rand(2, 3, CROP, CROP)
    net.eval()
    assert torch.allclose(v.net(x), net(x))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_verifier(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_verifier(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a grasp-detector verifier"):
        load_verifier(tmp_path / "other.pt")


def test_a_checkpoint_carries_its_crop_side_and_context(tmp_path):
    img = np.zeros((224, 224, 3), np.uint8)
    img[100:124, 100:124] = 255  # a white 24 px square
    (tight,) = crop_boxes(img, np.array([[100, 100, 124, 124]]), 48, 1.0)
    assert tight.shape == (48, 48, 3) and tight[2:-2, 2:-2].min() == 255  # the box only
    net = VerifierNet((8, 16, 16), crop=48)
    save_verifier(net, tmp_path / "v48.pt", {"widths": [8, 16, 16], "crop": 48, "context": 1.6})
    v = load_verifier(tmp_path / "v48.pt")
    assert v.net.crop == 48 and v.context == 1.6
    p = v.probabilities(img, np.array([[100, 100, 124, 124]], np.float32))
    assert p.shape == (1, len(LABELS)) and np.isclose(p.sum(), 1.0)
    with pytest.raises(ValueError, match="multiple of 8"):
        VerifierNet((8, 16, 16), crop=30)


def _constant_verifier(path, logits):
    net = VerifierNet((8, 16, 16))
    with torch.no_grad():  # a net that always says the same: logits from the bias only
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(torch.tensor(logits))
    save_verifier(net, path, {"widths": [8, 16, 16]})
    return path


def test_rescore_keeps_the_detectors_class_and_merges_duplicates(tmp_path):
    v = load_verifier(_constant_verifier(tmp_path / "v.pt", [0.0, 0.0, 0.0, 5.0, 0.0]))  # toroid
    p_toroid = np.exp(5) / (np.exp(5) + 4)
    raw = {
        "boxes": np.array([[10, 10, 40, 40], [11, 10, 41, 40], [100, 100, 130, 130]], np.float32),
        "labels": np.array([3, 2, 1]),
        "scores": np.array([0.9, 0.3, 0.8], np.float32),
    }
    out = rescore(np.zeros((224, 224, 3), np.uint8), raw, v)
    # the duplicate box on the first object is merged; the verifier never changes a class:
    # the second object stays the detector's cylinder although the verifier says toroid
    assert list(out["labels"]) == [3, 1]
    # where both agree the verifier's probability is the score; where they differ the
    # detector's score multiplies in (both networks must support the box)
    assert np.allclose(out["scores"], [p_toroid, p_toroid * 0.8], atol=1e-4)
    empty = rescore(np.zeros((224, 224, 3), np.uint8), {"boxes": np.zeros((0, 4))}, v)
    assert len(empty["labels"]) == 0


def test_an_ensemble_averages_its_members_and_names_them(tmp_path):
    from grasp_detector.checkpoint import load_verifiers
    from grasp_detector.verifier import VerifierEnsemble

    a = _constant_verifier(tmp_path / "a.pt", [0.0, 5.0, 0.0, 0.0, 0.0])  # cylinder
    b = _constant_verifier(tmp_path / "b.pt", [0.0, 0.0, 0.0, 0.0, 5.0])  # unknown
    assert not isinstance(load_verifiers(str(a)), VerifierEnsemble)
    ens = load_verifiers(f"{a},{b}")
    assert isinstance(ens, VerifierEnsemble) and len(ens.members) == 2
    one = [load_verifier(a), load_verifier(b)]
    assert ens.model_id == f"{one[0].model_id}+{one[1].model_id}"
    img, box = np.zeros((224, 224, 3), np.uint8), np.array([[10, 10, 40, 40]], np.float32)
    want = (one[0].probabilities(img, box) + one[1].probabilities(img, box)) / 2
    np.testing.assert_allclose(ens.probabilities(img, box), want, atol=1e-6)
    assert np.isclose(want[0, 1], want[0, 4])  # half cylinder, half unknown
    with pytest.raises(CheckpointError, match="does not exist"):
        load_verifiers(f"{a},{tmp_path / 'missing.pt'}")
    from grasp_detector.detect import make_detector
    from grasp_detector.model import DEFAULT_WEIGHTS

    det = make_detector("faster-rcnn", DEFAULT_WEIGHTS, verifier=f"{a},{b}")  # as the CLI has it
    assert det.model_id.endswith(f"+{ens.model_id}+flips") and det.verifier.views == 4
    assert all(m.views == 4 for m in det.verifier.members)  # set once, not per frame
    assert det.detect(img) == []  # half unknown everywhere: nothing reaches 0.5


def test_shipped_verifiers_are_small_and_documented():
    from grasp_detector.model import WEIGHTS_DIR
    from grasp_detector.verifier import DEFAULT_VERIFIERS

    assert DEFAULT_VERIFIER in DEFAULT_VERIFIERS
    for path in DEFAULT_VERIFIERS:
        assert path.stat().st_size < 20e6
        v = load_verifier(path)
        assert v.meta["train_minutes"] > 0 and v.meta["data"]
        assert v.model_id in (WEIGHTS_DIR / "MODEL_CARD.md").read_text()


def test_training_stops_at_a_non_finite_loss_before_the_step():
    n = 2
    data = DetectionSet(
        images=[np.zeros((224, 224, 3), np.uint8)] * n,
        boxes=[np.array([[50, 50, 80, 80]], np.float32)] * n,
        labels=[np.array([1])] * n,
        image_ids=list(range(n)),
        records=[{}] * n,
        coco={},
        path=Path("."),
        hard=[np.zeros((0, 4), np.float32)] * n,
        truncation=[np.zeros(1, np.float32)] * n,
    )
    net = VerifierNet((8, 16, 16))
    with torch.no_grad():
        net.head[-1].bias.fill_(float("nan"))
    before = [p.detach().clone() for p in net.features.parameters()]
    args = argparse.Namespace(
        lr=4e-3,
        minutes=1.0,
        batch=128,
        no_progress=True,
        crop=CROP,
        context=1.3,
        bf16=False,
        metric=0.0,
    )
    with pytest.raises(NonFiniteLoss, match="verifier epoch 1, step 1"):
        fit(net, data, args, np.random.default_rng(0))
    assert all(torch.equal(a, b) for a, b in zip(before, net.features.parameters(), strict=True))


@pytest.mark.parametrize("k", range(4))
@pytest.mark.parametrize("flip", [False, True])
def test_the_geometry_turns_with_its_crop_as_if_the_frame_had_turned(k, flip):
    """augment()'s geometry equals box_geometry of the box the turned frame would have."""
    from grasp_detector.verifier import box_geometry
    from grasp_detector_train.augment import dihedral
    from grasp_detector_train.verifier_train import augment

    img = np.zeros((224, 224, 3), np.uint8)
    box = np.array([[30, 50, 80, 70]], np.float32)
    _, turned = dihedral(img, box, k, flip)

    class Fixed:  # the rotation and the mirror augment() draws, then its colour jitter
        def __init__(self):
            self.r = np.random.default_rng(0)

        def integers(self, n):
            return k

        def random(self):
            return 0.0 if flip else 1.0

        def __getattr__(self, name):
            return getattr(self.r, name)

    crop = np.zeros((1, 32, 32, 3), np.uint8)
    _, g = augment(crop, box_geometry(box, 224), Fixed())
    np.testing.assert_allclose(g, box_geometry(turned, 224), atol=1e-5)


def test_a_geometry_verifier_round_trips_and_reads_place_and_size(tmp_path):
    from grasp_detector.verifier import Verifier

    net = VerifierNet((8, 16, 16), geometry=True)
    path = tmp_path / "g.pt"
    save_verifier(net, path, {"widths": [8, 16, 16], "geometry": True})
    v = load_verifier(path)
    assert v.net.geometry
    img = np.zeros((224, 224, 3), np.uint8)
    a = Verifier(v.net, v.model_id, v.meta).probabilities(img, np.array([[10, 10, 40, 40.0]]))
    b = v.probabilities(img, np.array([[150, 150, 180, 180.0]]))  # same black crop, elsewhere
    assert a.shape == (1, 5) and not np.allclose(a, b)


def test_dihedral_views_turn_the_box_geometry_with_the_crop():
    from grasp_detector.verifier import box_geometry, dihedral_views

    box = np.array([[150, 40, 190, 60]], np.float32)  # right of centre, near the top
    img = np.zeros((224, 224, 3), np.uint8)
    img[40:60, 150:190] = 255
    x = torch.from_numpy(img).permute(2, 0, 1)[None].float()
    g = box_geometry(box, 224)
    xs, gs = dihedral_views(x, g, 8)
    assert xs.shape == (8, 3, 224, 224) and gs.shape == (8, 4)
    for k in range(8):  # each view's geometry is that of the box in the turned frame
        frame = xs[k, 0].numpy() > 0
        ys, xx = np.nonzero(frame)
        turned = np.array([[xx.min(), ys.min(), xx.max() + 1, ys.max() + 1]], np.float32)
        assert np.allclose(gs[k].numpy(), box_geometry(turned, 224)[0], atol=1e-5), k
    with pytest.raises(ValueError, match="views must be"):
        dihedral_views(x, g, 3)


def test_verifier_views_average_the_turned_crops(tmp_path):
    net = VerifierNet((8, 16, 16))
    save_verifier(net, tmp_path / "v.pt", {"widths": [8, 16, 16]})
    v = load_verifier(tmp_path / "v.pt")
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (224, 224, 3), dtype=np.uint8)
    boxes = np.array([[20, 30, 60, 80], [100, 100, 150, 130]], np.float32)
    one = v.probabilities(img, boxes)
    v.views = 4
    four = v.probabilities(img, boxes)
    c = torch.from_numpy(crop_boxes(img, boxes)).permute(0, 3, 1, 2).float() / 255
    turned = [c, c.flip(3), torch.rot90(c, 1, (2, 3)), torch.rot90(c, 1, (2, 3)).flip(3)]
    with torch.inference_mode():
        want = torch.stack([torch.softmax(v.net(t), 1) for t in turned]).mean(0).numpy()
    assert np.allclose(four, want, atol=1e-5) and not np.allclose(four, one, atol=1e-4)


def test_metric_crops_show_true_size():
    """With a metric window a crop is at least metric_side wide, so two discs of one pixel
    size seen from different heights differ in the crop as they do on the table, and a box
    larger than the window keeps its own context."""
    from grasp_detector.verifier import metric_side

    fx = 200.0
    img = np.zeros((224, 224, 3), np.uint8)
    img[100:120, 100:120] = 255
    box = np.array([[100, 100, 120, 120]], np.float32)
    plain = crop_boxes(img, box, 32, 1.3)[0]
    near = crop_boxes(img, box, 32, 1.3, metric_side(0.25, 0.075, fx))[0]  # camera low: many px/m
    far = crop_boxes(img, box, 32, 1.3, metric_side(0.45, 0.075, fx))[0]
    white = [int((c[..., 0] > 127).sum()) for c in (plain, far, near)]
    # 20 px seen from low down is a smaller object than 20 px seen from high up, and so looks
    assert white[0] > white[1] > white[2] > 0
    big = np.array([[40, 40, 180, 180]], np.float32)
    np.testing.assert_array_equal(
        crop_boxes(img, big, 32, 1.3, metric_side(0.35, 0.075, fx)), crop_boxes(img, big, 32, 1.3)
    )
    with pytest.raises(ValueError, match="not above the objects"):
        metric_side(0.02, 0.075, fx)
    with pytest.raises(ValueError, match="focal length 0.0 px is not positive"):
        metric_side(0.35, 0.075, 0.0)


def test_a_metric_window_spans_what_the_sim_camera_renders():
    """Independent of metric_side's arithmetic: the sim renders the parallelepiped (its
    length in metres from the catalogue, its top at a known height) straight below the
    camera at the observation pose; the pixels its rendered box spans along its length,
    rescaled from its top's depth to METRIC_DEPTH (the pinhole ratio of depths), are what
    metric_side gives for that length with the frame's own camera."""
    import mujoco

    from grasp_bus.messages import camera_height
    from grasp_detector.verifier import METRIC_DEPTH, metric_side
    from grasp_sim.catalogue import OBJECT_SPECS
    from grasp_sim.render import FrameRenderer, mask_box, object_masks
    from grasp_sim.world import World

    world = World()
    world.reset(7, objects=["parallelepiped"], distractors=0)
    world.teleport_arm(world.observation_pose())
    mujoco.mj_forward(world.model, world.data)
    x, y = world.camera_pose()[0][:2]
    world.reset(7, objects=["parallelepiped"], distractors=0, poses={"parallelepiped": (x, y, 0)})
    world.teleport_arm(world.observation_pose())
    mujoco.mj_forward(world.model, world.data)
    cam = world.camera_model()
    renderer = FrameRenderer(world)
    try:
        g = renderer.snapshot(world, segmentation=True)
        mask = object_masks(world, renderer.render_segmentation(g))["parallelepiped"]
    finally:
        renderer.close()
    x1, y1, x2, y2 = mask_box(mask)
    spec = OBJECT_SPECS["parallelepiped"]
    length, top = spec.size[0], spec.size[2]  # (length, width, height) in metres, on the table
    h = camera_height(cam)
    seen = max(x2 - x1, y2 - y1) * (h - top) / (h - METRIC_DEPTH)  # its top, at METRIC_DEPTH
    assert 30 < seen < 80  # a sizeable object: one pixel is a few per cent
    assert metric_side(h, length, cam.fx) == pytest.approx(seen, rel=0.04)


def test_the_box_channel_draws_the_box_into_its_crop_and_survives_the_augment(tmp_path):
    """A faint object's box is still readable: channel 3 is the box at its crop scale, the
    RGB channels are as without it, the augment turns it with the crop and never recolours
    it, and a box-channel checkpoint round-trips."""
    from grasp_detector.verifier import box_mask
    from grasp_detector_train.verifier_train import augment

    m = box_mask(8, 2.0, 2.5, 6.0, 4.0)  # 4 px wide, 1.5 px high, half a pixel on top
    assert m.sum() == pytest.approx(255 * 4 * 1.5, abs=8)
    assert m[3, 2:6].min() == 255 and m[2, 2:6].max() == 128 and m[:, :2].max() == 0
    img = np.full((224, 224, 3), 90, np.uint8)  # a box on a bare table: no edge to see
    box = np.array([[100, 100, 124, 124]], np.float32)
    (c,) = crop_boxes(img, box, 32, 1.3, 0.0, box_channel=True)
    assert c.shape == (32, 32, 4)
    np.testing.assert_array_equal(c[..., :3], crop_boxes(img, box, 32, 1.3)[0])
    inside = c[..., 3] == 255
    side = 32 / 1.3  # the box spans 1/1.3 of the crop, centred
    assert inside.sum() == pytest.approx((side - 2) ** 2, rel=0.15) and inside[16, 16]
    assert c[0, 0, 3] == 0
    rng = np.random.default_rng(0)
    crops = np.repeat(c[None], 16, axis=0)
    out, _ = augment(crops, np.zeros((16, 4), np.float32), rng)
    for o in out:  # a centred square box: every dihedral turn leaves the mask as it was
        np.testing.assert_array_equal(o[..., 3], c[..., 3])
    net = VerifierNet((8, 16, 16), box_channel=True)
    meta = {"widths": [8, 16, 16], "box_channel": True, "metric": 0.075}
    save_verifier(net, tmp_path / "b.pt", meta)
    v = load_verifier(tmp_path / "b.pt")
    assert v.net.box_channel and v.net.features[0].in_channels == 4
    two = np.array([[100, 100, 112, 112], [90, 90, 130, 130.0]])  # both within the 56 px window
    small, large = v.probabilities(img, two, camera=_camera(0.3))
    assert not np.allclose(small, large)  # the same flat table, only the box differs


def _camera(z: float, fx: float = 200.0):
    """A 224 px camera ``z`` m above the table, looking straight down."""
    from grasp_bus.messages import CameraModel

    return CameraModel(
        fx=fx, fy=fx, cx=112, cy=112, width=224, height=224, position=[0.3, 0, z],
        rotation=[1, 0, 0, 0, 1, 0, 0, 0, 1],
    )  # fmt: skip


def test_a_crop_only_verifier_never_computes_the_box_geometry(monkeypatch):
    """The served verifiers read no geometry, so they must not pay for it on every call."""
    import grasp_detector.verifier as v
    from grasp_detector.checkpoint import load_verifier

    ver = load_verifier(v.DEFAULT_VERIFIER)
    assert not ver.net.geometry

    def boom(*_a, **_k):
        raise AssertionError("box_geometry computed for a crop-only verifier")

    monkeypatch.setattr(v, "box_geometry", boom)
    box = np.array([[100, 100, 130, 125]], np.float32)
    probs = ver.probabilities(np.zeros((224, 224, 3), np.uint8), box, camera=_camera(0.35))
    assert probs.shape == (1, 5)
