"""The detector's hard cases are what they say they are, and a pure function of the seed."""

from __future__ import annotations

import colorsys
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from grasp_sim.catalogue import OBJECT_SPECS  # noqa: E402
from grasp_sim.dataset import make_detection, render_view, truncations  # noqa: E402
from grasp_sim.hard import (  # noqa: E402
    CUT_RANGES,
    HARD_CASES,
    draw_hard_view,
    occlusion,
)
from grasp_sim.render import FrameRenderer, object_masks  # noqa: E402
from grasp_sim.shadows import gripper_geoms, shaded, shadow_boxes  # noqa: E402
from grasp_sim.world import World  # noqa: E402

SEEDS = range(700, 706)


@pytest.fixture(scope="module")
def world():
    return World()


@pytest.fixture(scope="module")
def renderer(world):
    r = FrameRenderer(world)
    yield r
    r.close()


def _subject(view, name):
    return next(p for p in view.scene.placements if p.name == name)


@pytest.mark.parametrize("case", HARD_CASES)
def test_each_case_is_a_pure_function_of_its_seed(world, renderer, case):
    a = draw_hard_view(world, renderer, 701, case)
    world.reset(3)  # whatever the world held before must not matter
    b = draw_hard_view(world, renderer, 701, case)
    assert a.view.scene == b.view.scene and a.subject == b.subject
    np.testing.assert_allclose(a.view.arm_q, b.view.arm_q)


def test_unknown_case_is_refused(world, renderer):
    with pytest.raises(ValueError, match="unknown hard case"):
        draw_hard_view(world, renderer, 1, "fog")


def test_low_contrast_paints_the_subject_close_to_the_table(world, renderer):
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "low_contrast")
        grey = float(np.mean(h.view.scene.table_rgba[:3]))
        _, sat, v = colorsys.rgb_to_hsv(*_subject(h.view, h.subject).rgba[:3])
        assert sat <= 0.35 + 1e-9
        assert 0.06 - 1e-9 <= abs(v / grey - 1) <= 0.15 + 1e-9 or v in (0.0, 1.0)


def test_deep_shadow_puts_the_subject_on_the_shadow_side_of_a_tall_object(world, renderer):
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "deep_shadow")
        key = h.view.scene.lights[0]
        assert max(key.ambient) <= 0.04 and max(h.view.scene.lights[1].diffuse) <= 0.05
        travel = np.array(key.dir[:2]) / np.linalg.norm(key.dir[:2])
        o, p = _subject(h.view, h.occluder), _subject(h.view, h.subject)
        d = np.array([p.x - o.x, p.y - o.y])
        assert np.dot(d / np.linalg.norm(d), travel) > 0.99  # straight down-light of it


def test_discs_centre_the_camera_on_the_cylinder_among_round_unknowns(world, renderer):
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "discs")
        assert h.subject == "cylinder" and "distractor5" in h.view.scene.distractors
        world.apply(h.view.scene)
        rgb, seg = render_view(world, renderer, h.view.arm_q)
        ys, xs = np.nonzero(object_masks(world, seg)["cylinder"])
        assert abs(xs.mean() - 112) < 6 and abs(ys.mean() - 112) < 6  # seen from straight above


def test_occluded_subject_touches_its_occluder_and_is_partly_hidden(world, renderer):
    hidden = []
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "occluded")
        o, p = _subject(h.view, h.occluder), _subject(h.view, h.subject)
        gap = np.hypot(p.x - o.x, p.y - o.y) - (
            OBJECT_SPECS[h.occluder].radius + OBJECT_SPECS[h.subject].radius
        )
        assert 0.002 - 1e-9 <= gap <= 0.008 + 1e-9
        world.apply(h.view.scene)
        render_view(world, renderer, h.view.arm_q)
        q_before = world.data.qpos.copy()
        hidden.append(occlusion(world, renderer, h.subject, h.occluder))
        assert np.array_equal(world.data.qpos, q_before)  # the occluder is put back exactly
    assert all(0.0 <= x <= 1.0 for x in hidden) and max(hidden) > 0.05, hidden


def test_arm_shadow_lays_a_gripper_shadow_on_a_subject_in_view(world, renderer):
    got = []
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "arm_shadow")
        assert h.view.scene.lights == world.draw(s, objects=list(h.view.scene.objects)).lights
        world.apply(h.view.scene)
        world.teleport_arm(h.view.arm_q)
        cut = truncations(world, renderer, [h.subject], renderer.height)[h.subject]
        dark = shaded(world, renderer, h.subject)
        got.append((cut, dark))
    assert all(c <= 0.25 for c, _ in got), got
    assert sum(0.1 <= d <= 0.9 for _, d in got) >= len(got) - 1, got  # a patch, mostly


def test_shaded_counts_only_the_key_lights_shadows(world, renderer):
    h = draw_hard_view(world, renderer, 702, "arm_shadow")
    world.apply(h.view.scene)
    world.teleport_arm(h.view.arm_q)
    assert shaded(world, renderer, h.subject) > 0.0
    assert gripper_geoms(world)  # the casters exist for this gripper
    key = int(world.model.light("key").id)
    old = int(world.model.light_castshadow[key])
    world.model.light_castshadow[key] = 0
    try:  # with no shadow cast, nothing is darker than without shadows
        assert shaded(world, renderer, h.subject) == 0.0
    finally:
        world.model.light_castshadow[key] = old


def test_shadow_boxes_lie_on_shadows_beside_the_objects(world, renderer):
    found = 0
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, "arm_shadow")
        world.apply(h.view.scene)
        rgb, seg = render_view(world, renderer, h.view.arm_q)
        boxes = shadow_boxes(world, renderer, rgb, seg, np.random.default_rng(s))
        on_object = np.zeros(seg.shape, bool)
        for m in object_masks(world, seg).values():
            on_object |= m
        for x1, y1, x2, y2 in boxes:
            assert 0 <= x1 < x2 <= 224 and 0 <= y1 < y2 <= 224
            patch = on_object[int(y1) : int(y2), int(x1) : int(x2)]
            assert patch.mean() < 0.7  # a shadow beside an object, not the object
        found += len(boxes)
        key = int(world.model.light("key").id)
        old = int(world.model.light_castshadow[key])
        world.model.light_castshadow[key] = 0
        try:  # no cast shadow, no shadow box
            flat, _ = render_view(world, renderer, h.view.arm_q)
            assert shadow_boxes(world, renderer, flat, seg, np.random.default_rng(s)) == []
        finally:
            world.model.light_castshadow[key] = old
    assert found >= len(SEEDS)  # the gripper's shadow is in these views


@pytest.mark.parametrize("case", sorted(CUT_RANGES))
def test_the_frame_cuts_the_subject_by_the_cases_share(world, renderer, case):
    lo, hi = CUT_RANGES[case]
    got = []
    for s in SEEDS:
        h = draw_hard_view(world, renderer, s, case)
        world.apply(h.view.scene)
        world.teleport_arm(h.view.arm_q)
        got.append(truncations(world, renderer, [h.subject], renderer.height)[h.subject])
    assert sum(lo <= t <= hi for t in got) >= len(got) - 1, got


def test_a_hard_dataset_marks_each_images_case_and_subject(tmp_path):
    summary = make_detection(12, 12, 5, tmp_path, hard_p=1.0, progress=False)
    assert sum(summary["hard_cases"].values()) == 12
    coco = json.loads((tmp_path / "test.json").read_text())
    for im in coco["images"]:
        assert im["hard_case"] in HARD_CASES and im["subject"]
        assert all(len(b) == 4 for b in im["shadow_boxes"])
        subj = [a for a in coco["annotations"] if a["image_id"] == im["id"] and a.get("subject")]
        assert len(subj) == int(im["subject_annotated"])
        if subj and im["hard_case"] == "occluded":
            assert 0.0 <= subj[0]["occlusion"] <= 1.0
