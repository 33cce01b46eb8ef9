"""World: models compile and step cleanly, seeded scenes are deterministic and valid."""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import mujoco
import numpy as np
import pytest

from grasp_robotics.kinematics import Scara
from grasp_sim.world import (
    ARM_JOINTS,
    CAMERA,
    GRIPPERS,
    OBJECT_CLASSES,
    OBJECT_SPECS,
    World,
    min_distance,
)

FIXTURE = (
    Path(__file__).resolve().parents[2] / "robotics" / "tests" / "data" / "scara_description.json"
)


@pytest.fixture(scope="module")
def world() -> World:
    return World()


def _snapshot(w: World) -> dict[str, np.ndarray]:
    m, d = w.model, w.data
    return {
        "qpos": d.qpos.copy(),
        "geom_rgba": m.geom_rgba.copy(),
        "geom_matid": m.geom_matid.copy(),
        "mat_rgba": m.mat_rgba.copy(),
        "light_pos": m.light_pos.copy(),
        "light_dir": m.light_dir.copy(),
        "light_diffuse": m.light_diffuse.copy(),
        "light_ambient": m.light_ambient.copy(),
    }


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_model_steps_clean(world: World, gripper: str) -> None:
    world.reset(11, gripper, distractors=5)
    m = world.model
    assert [m.joint(i).name for i in range(4)] == list(ARM_JOINTS)
    assert m.camera(CAMERA).id >= 0
    assert m.vis.global_.offwidth >= 224 and m.vis.global_.offheight >= 224
    world.set_gripper("close")
    world.step(200)  # 2 s
    assert world.warnings() == {}
    assert np.all(np.isfinite(world.data.qpos)) and np.all(np.isfinite(world.data.qacc))
    np.testing.assert_allclose(world.arm_q(), world.observation_pose(), atol=1e-3)


def test_reset_is_deterministic(world: World) -> None:
    world.reset(42, None, distractors=2)
    a = _snapshot(world)
    g = world.gripper
    world.reset(7, "three" if g == "two" else "two", objects=["toroid"], distractors=1)
    world.reset(42, None, distractors=2)
    assert world.gripper == g
    b = _snapshot(world)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    other = World()
    other.reset(42, None, distractors=2)
    for k in a:
        assert np.array_equal(a[k], _snapshot(other)[k]), k
    world.reset(43, g, distractors=2)
    c = _snapshot(world)
    assert not np.array_equal(a["qpos"], c["qpos"])
    assert not np.array_equal(a["geom_rgba"], c["geom_rgba"])
    assert not np.array_equal(a["light_dir"], c["light_dir"])


def test_bad_arguments_raise(world: World) -> None:
    with pytest.raises(ValueError, match="gripper"):
        world.reset(0, "four")
    with pytest.raises(ValueError, match="object"):
        world.reset(0, "two", objects=["cube"])
    with pytest.raises(ValueError, match="distractors"):
        world.reset(0, "two", distractors=99)
    with pytest.raises(ValueError):
        world.set_gripper("squeeze")


def test_scene_contents(world: World) -> None:
    info = world.reset(3, "two", objects=["toroid", "cylinder"], distractors=2)
    assert info.objects == ["cylinder", "toroid"]
    assert len(info.distractors) == 2
    names = [s.name for s in world.object_states()]
    assert names == info.objects + info.distractors
    info = world.reset(3, "three")
    assert info.objects == list(OBJECT_CLASSES) and info.distractors == []


def test_objects_in_workspace_without_overlap(world: World) -> None:
    xmin, xmax, ymin, ymax = world.workspace()
    for seed in range(40):
        world.reset(seed, None, distractors=seed % 3)
        states = world.object_states()
        for s in states:
            assert xmin <= s.pos[0] <= xmax and ymin <= s.pos[1] <= ymax, s
            assert s.pos[2] == pytest.approx(OBJECT_SPECS[s.name].rest_z, abs=2e-3), s
        for i, a in enumerate(states):
            for b in states[i + 1 :]:
                dist = np.linalg.norm(a.pos[:2] - b.pos[:2])
                need = min_distance(OBJECT_SPECS[a.name].radius, OBJECT_SPECS[b.name].radius)
                assert dist >= need - 1e-3, (seed, a.name, b.name)


def test_yaw_and_size_reported(world: World) -> None:
    world.reset(5, "two")
    box = next(s for s in world.object_states() if s.name == "parallelepiped")
    xmat = np.zeros(9)
    mujoco.mju_quat2Mat(xmat, box.quat)
    assert math.atan2(xmat[3], xmat[0]) == pytest.approx(box.yaw)
    assert box.size == (0.07, 0.036, 0.05)
    gid = world.model.geom("parallelepiped").id
    assert world.object_of_geom(gid) == "parallelepiped"
    assert world.object_of_geom(world.model.geom("table").id) is None
    world.reset(5, "two", objects=["cylinder"])
    assert world.object_of_geom(gid) is None  # parked


@pytest.mark.parametrize("gripper", GRIPPERS)
def test_fk_matches_simulation(world: World, gripper: str) -> None:
    world.reset(1, gripper)
    scara = Scara.from_description(world.description())
    rng = np.random.default_rng(1)
    for _ in range(25):
        q = rng.uniform(scara.lower, scara.upper)
        world.teleport_arm(q)
        pos, yaw = world.tcp_pose()
        x, y, z, fyaw = scara.fk(q)
        np.testing.assert_allclose(pos, (x, y, z), atol=1e-9)
        assert math.cos(yaw - fyaw) == pytest.approx(1.0)
        cam, rot = world.camera_pose()
        off = np.array(world.description().camera_mount.offset_tool)
        tool = np.array(
            [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
        )
        np.testing.assert_allclose(cam, pos + tool @ off, atol=1e-9)
        np.testing.assert_allclose(rot[:, 2], (0, 0, 1), atol=1e-9)  # looks straight down


def test_observation_pose_sees_workspace(world: World) -> None:
    world.reset(2, "two")
    fx, fy, cx, cy = world.camera_intrinsics()
    pos, rot = world.camera_pose()
    xmin, xmax, ymin, ymax = world.workspace()
    for x in (xmin - 0.045, xmax + 0.045):
        for y in (ymin - 0.045, ymax + 0.045):
            for z in (0.0, 0.06):
                p = rot.T @ (np.array([x, y, z]) - pos)
                u, v = cx + fx * p[0] / -p[2], cy - fy * p[1] / -p[2]
                assert 0 <= u <= 224 and 0 <= v <= 224, (x, y, z, u, v)


def test_gripper_open_close(world: World) -> None:
    world.reset(4, "two", objects=["cylinder"])
    grip = world.description().mounted
    assert grip.name == "two"
    assert world.gripper_opening() == pytest.approx(grip.max_opening)
    assert grip.max_opening >= 0.09
    opening, held = world.actuate_gripper("close")
    assert held is None and opening == pytest.approx(grip.min_opening, abs=2e-3)
    opening, _ = world.actuate_gripper("open")
    assert opening == pytest.approx(grip.max_opening, abs=2e-3)


def test_description_fixture_up_to_date(world: World) -> None:
    """services/robotics/tests/data/scara_description.json must equal World().description()."""
    world.reset(0, "two")
    current = world.description()
    current.validate()
    assert msgspec.to_builtins(current) == json.loads(FIXTURE.read_text()), (
        'regenerate: python -c "import msgspec; from grasp_sim.world import World; '
        "open('services/robotics/tests/data/scara_description.json', 'wb').write(msgspec.json.format("
        "msgspec.json.encode(World().description()), indent=2) + b'\\n')\""
    )
    for g in GRIPPERS:
        world.reset(0, g)
        d = world.description()
        assert d.gripper == g and d.mounted.name == g
        assert d.geometry.tcp_z0 == pytest.approx(current.geometry.tcp_z0)
        assert d.camera_mount.offset_tool == pytest.approx(current.camera_mount.offset_tool)


def test_one_seed_is_one_layout_whichever_gripper():
    w = World()
    w.reset(21, gripper="two")
    a = {o.name: o.pos.copy() for o in w.object_states()}
    w.reset(21, gripper="three")
    b = {o.name: o.pos.copy() for o in w.object_states()}
    assert a.keys() == b.keys()
    for name in a:
        assert np.allclose(a[name][:2], b[name][:2], atol=1e-6)


def test_poses_override_and_their_errors():
    w = World()
    w.reset(2, poses={"cylinder": [0.62, 0.0, 0.3]})
    cyl = next(o for o in w.object_states() if o.name == "cylinder")
    assert np.allclose(cyl.pos[:2], [0.62, 0.0], atol=2e-3)
    with pytest.raises(ValueError, match="not in the scene"):
        w.reset(2, objects=["toroid"], poses={"cylinder": [0.3, 0.0, 0.0]})
    with pytest.raises(ValueError, match="finite"):
        w.reset(2, poses={"cylinder": [0.3, float("nan"), 0.0]})
