"""Scara kinematics against the description fixture dumped from grasp_sim's World.

The fixture keeps these tests free of grasp_sim/mujoco; services/sim/tests/test_world.py
checks that it still matches World.description().
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from grasp_bus.messages import RobotDescription
from grasp_robotics.kinematics import Scara, min_jerk, wrap_angle

FIXTURE = Path(__file__).parent / "data" / "scara_description.json"


@pytest.fixture(scope="module")
def desc() -> RobotDescription:
    return msgspec.json.decode(FIXTURE.read_bytes(), type=RobotDescription)


@pytest.fixture(scope="module")
def scara(desc: RobotDescription) -> Scara:
    return Scara.from_description(desc)


def _random_q(scara: Scara, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(scara.lower, scara.upper)


def test_from_description_reads_geometry(desc: RobotDescription, scara: Scara) -> None:
    assert scara.l1 == pytest.approx(desc.geometry.l1)
    assert scara.l2 == pytest.approx(desc.geometry.l2)
    assert [j.name for j in scara.joints] == ["shoulder", "elbow", "lift", "wrist"]
    assert np.all(scara.max_velocity > 0)


def test_fk_ik_round_trip(scara: Scara) -> None:
    rng = np.random.default_rng(0)
    for _ in range(500):
        q = _random_q(scara, rng)
        x, y, z, yaw = scara.fk(q)
        side = "right" if q[1] >= 0 else "left"
        q2 = scara.ik(x, y, z, yaw, elbow=side)
        assert scara.within_limits(q2)
        np.testing.assert_allclose(scara.fk(q2)[:3], (x, y, z), atol=1e-9)
        assert abs(wrap_angle(scara.fk(q2)[3] - yaw)) < 1e-9
        np.testing.assert_allclose(q2[:3], q[:3], atol=1e-6)
        auto = scara.ik(x, y, z, yaw, q_ref=q)
        np.testing.assert_allclose(scara.fk(auto)[:3], (x, y, z), atol=1e-9)
        assert scara.reachable(x, y, z, yaw)


def test_workspace_is_reachable(desc: RobotDescription, scara: Scara) -> None:
    xmin, xmax, ymin, ymax = desc.workspace
    zmin, zmax = scara.z_range()
    for x in np.linspace(xmin, xmax, 7):
        for y in np.linspace(ymin, ymax, 7):
            for z in (zmin + 0.002, zmax - 0.002):
                for yaw in (-3.0, 0.0, 1.5):
                    assert scara.reachable(x, y, z, yaw)


@pytest.mark.parametrize(
    ("target", "reason"),
    [
        ((0.7, 0.0, 0.2, 0.0), "outside reach annulus"),
        ((0.02, 0.01, 0.2, 0.0), "outside reach annulus"),
        ((0.3, 0.0, 0.9, 0.0), "height limit"),
        ((0.3, 0.0, -0.05, 0.0), "height limit"),
        ((-0.545, 0.0, 0.2, 0.0), "shoulder joint limit"),
        ((0.1, 0.0, 0.2, 0.0), "elbow joint limit"),
    ],
)
def test_unreachable_targets_raise(scara: Scara, target: tuple, reason: str) -> None:
    with pytest.raises(ValueError, match="unreachable") as err:
        scara.ik(*target)
    assert reason in str(err.value)
    assert not scara.reachable(*target)


def test_yaw_symmetry_picks_smallest_wrist(scara: Scara) -> None:
    x, y, z = 0.35, 0.05, 0.1
    base = scara.ik(x, y, z, 0.0, elbow="right")
    tool_yaw = base[0] + base[1] + 2.5  # would need wrist 2.5 rad
    q_full = scara.ik(x, y, z, tool_yaw, elbow="right")
    q_pi = scara.ik(x, y, z, tool_yaw, elbow="right", yaw_symmetry=math.pi)
    q_third = scara.ik(x, y, z, tool_yaw, elbow="right", yaw_symmetry=2 * math.pi / 3)
    assert q_full[3] == pytest.approx(2.5)
    assert q_pi[3] == pytest.approx(2.5 - math.pi)
    assert abs(q_third[3]) <= math.pi / 3 + 1e-9
    q_any = scara.ik(x, y, z, tool_yaw, elbow="right", yaw_symmetry=0.0)
    assert q_any[3] == 0.0


def test_elbow_choice(scara: Scara) -> None:
    right = scara.ik(0.35, 0.0, 0.2, 0.0, elbow="right")
    left = scara.ik(0.35, 0.0, 0.2, 0.0, elbow="left")
    assert right[1] > 0 > left[1]
    assert np.allclose(scara.ik(0.35, 0.0, 0.2, 0.0, q_ref=left), left)
    assert np.allclose(scara.ik(0.35, 0.0, 0.2, 0.0), right)
    with pytest.raises(ValueError):
        scara.ik(0.35, 0.0, 0.2, 0.0, elbow="up")


def test_within_limits(scara: Scara) -> None:
    assert scara.within_limits((scara.lower + scara.upper) / 2)
    q = scara.upper.copy()
    q[0] += 0.1
    assert not scara.within_limits(q)


def test_min_jerk_respects_limits(scara: Scara) -> None:
    q0 = np.array([-1.0, 1.2, 0.4, -2.0])
    q1 = np.array([0.5, -0.3, 0.05, 1.0])
    duration = scara.min_jerk_duration(q0, q1)
    t = np.linspace(0.0, duration, 2001)
    traj = min_jerk(q0, q1, t, duration)
    np.testing.assert_allclose(traj[0], q0)
    np.testing.assert_allclose(traj[-1], q1)
    dt = t[1] - t[0]
    vel = np.diff(traj, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    assert np.all(np.abs(vel).max(axis=0) <= scara.max_velocity * 1.001)
    assert np.all(np.abs(acc).max(axis=0) <= scara.max_acceleration * 1.01)
