"""Scene drawing is a pure function of the seed, and World.reset = draw + apply, bit for bit.

The expectations in data/scene_draws.json were recorded from the World before the sim was split into modules (the
monolithic reset): a changed draw order, a changed draw or a changed apply shows up here.
``placed`` hashes each object's dropped pose (x, y, rest z, quaternion) as float64, ``params``
the model parameters a scene sets (colours, table material, lights, contacts, gravity
compensation), ``settled`` the objects' (x, y) after they settled (physics, rounded).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from grasp_sim.catalogue import DISTRACTORS, MAX_DISTRACTORS, OBJECT_SPECS, quat_z
from grasp_sim.scene import SceneSpec, draw_scene
from grasp_sim.world import World

PARAMS = (
    "geom_rgba",
    "geom_matid",
    "mat_rgba",
    "light_pos",
    "light_dir",
    "light_diffuse",
    "light_ambient",
    "light_specular",
    "geom_contype",
    "geom_conaffinity",
    "body_gravcomp",
)

CASES = json.loads((Path(__file__).parent / "data" / "scene_draws.json").read_text())["cases"]


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:20]


def _placed_digest(spec: SceneSpec) -> str:
    return _digest(
        np.array([p.x, p.y, OBJECT_SPECS[p.name].rest_z, *quat_z(p.yaw)], dtype=np.float64)
        for p in spec.placements
    )


@pytest.fixture(scope="module")
def world() -> World:
    return World()


@pytest.mark.parametrize(
    "case", CASES, ids=lambda c: f"{c['seed']}-{c['gripper']}-{c['objects']}-{c['distractors']}"
)
def test_draw_and_reset_match_the_recorded_scenes(world: World, case: dict) -> None:
    seed, gripper, objects, k = case["seed"], case["gripper"], case["objects"], case["distractors"]
    drawn, names, placed, params = (case[n] for n in ("drawn_gripper", "names", "placed", "params"))
    settled = case["settled"]
    names = tuple(names)
    spec = draw_scene(seed, gripper, objects, k)
    assert spec.gripper == drawn and tuple(spec.names) == names
    assert _placed_digest(spec) == placed
    info = world.reset(seed, gripper, objects=objects, distractors=k)
    assert world.scene == spec
    assert (info.gripper, tuple(info.objects + info.distractors)) == (drawn, names)
    assert _digest(getattr(world.model, p) for p in PARAMS) == params
    got = [float(v) for s in world.object_states() for v in s.pos[:2]]
    np.testing.assert_allclose(got, settled, atol=2e-6)


def test_draw_is_pure_and_reset_is_draw_plus_apply(world: World) -> None:
    a = draw_scene(17, None, ["toroid", "parallelepiped"], 3)
    assert draw_scene(17, None, ["toroid", "parallelepiped"], 3) == a
    assert draw_scene(17, None, ["parallelepiped", "toroid"], 3) == a
    assert world.draw(17, None, ["toroid", "parallelepiped"], 3) == a
    world.reset(17, None, objects=["toroid", "parallelepiped"], distractors=3)
    qpos = world.data.qpos.copy()
    world.reset(3)
    world.apply(a)
    assert np.array_equal(world.data.qpos, qpos)
    assert a.objects == ("parallelepiped", "toroid") and len(a.distractors) == 3
    other = "three" if a.gripper == "two" else "two"
    b = draw_scene(17, other, ["toroid", "parallelepiped"], 3)
    assert b.gripper == other and b.placements == a.placements and b.lights == a.lights


def test_poses_override_only_the_named_object() -> None:
    a = draw_scene(2)
    b = draw_scene(2, poses={"cylinder": [0.62, 0.0, 0.3]})
    assert (b.placements[0].x, b.placements[0].y, b.placements[0].yaw) == (0.62, 0.0, 0.3)
    assert b.placements[0].rgba == a.placements[0].rgba and b.placements[1:] == a.placements[1:]
    assert b.lights == a.lights and b.table_rgba == a.table_rgba


def test_distractor_limit_is_the_pool() -> None:
    assert MAX_DISTRACTORS == len(DISTRACTORS) == 6
    assert len(draw_scene(4, distractors=MAX_DISTRACTORS).distractors) == MAX_DISTRACTORS
    with pytest.raises(ValueError, match=r"distractors must be in \[0, 6\]"):
        draw_scene(4, distractors=MAX_DISTRACTORS + 1)
    with pytest.raises(ValueError, match="gripper"):
        draw_scene(4, "four")
    with pytest.raises(ValueError, match="object"):
        draw_scene(4, objects=["cube"])
