import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from grasp_bus.messages import RobotDescription
from grasp_planner.camera import image_angle_to_yaw, pixel_to_plane, world_to_pixel
from grasp_planner.trajectory import Limits, PlanningError, chain, hold, plan
from grasp_robotics.kinematics import Scara

DESC = msgspec.json.decode(
    (
        Path(__file__).parents[2] / "robotics" / "tests" / "data" / "scara_description.json"
    ).read_bytes(),
    type=RobotDescription,
)


@pytest.fixture
def kin():
    return Scara.from_description(DESC)


def test_plan_respects_limits_and_ends_exactly(kin):
    lim = Limits.from_scara(kin)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q0 = rng.uniform(kin.lower, kin.upper)
        q1 = rng.uniform(kin.lower, kin.upper)
        p = plan(q0, q1, lim, 0.01)
        assert np.allclose(p.points[0], q0) and np.array_equal(p.points[-1], q1)
        assert len(p.points) == math.ceil(p.duration / 0.01 - 1e-9) + 1
        vel = np.abs(np.diff(p.points, axis=0)) / 0.01
        assert np.all(vel <= lim.velocity * 1.001)
        acc = np.abs(np.diff(p.points, n=2, axis=0)) / 0.01**2
        assert np.all(acc <= lim.acceleration * 1.05)


def test_plan_is_time_optimal_against_a_bound(kin):
    lim = Limits.from_scara(kin)
    q0, q1 = np.zeros(4), np.array([1.0, 0, 0, 0])
    p = plan(q0, q1, lim, 0.01)
    # at least the time to cover 1 rad at max velocity, and not much slower than bang-bang
    assert (
        1.0 / lim.velocity[0]
        < p.duration
        < 1.0 / lim.velocity[0] + 2 * lim.velocity[0] / lim.acceleration[0] + 0.2
    )


def test_plan_rejects_bad_input(kin):
    lim = Limits.from_scara(kin)
    with pytest.raises(PlanningError, match="NaN"):
        plan(np.array([0, math.nan, 0, 0]), np.zeros(4), lim, 0.01)
    with pytest.raises(PlanningError, match="shapes"):
        plan(np.zeros(3), np.zeros(4), lim, 0.01)


def test_hold_is_stationary():
    p = hold(np.ones(4), 0.5, 0.01)
    assert len(p.points) == 51 and np.all(p.points == 1.0)


class _Cam:
    def __init__(self, pos, rot):
        self.fx = self.fy = 200.0
        self.cx = self.cy = 112.0
        self.position = list(pos)
        self.rotation = list(np.ravel(rot))


def test_pixel_plane_round_trip():
    yaw = 0.7
    rot = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    cam = _Cam([0.3, 0.1, 0.5], rot)
    p = np.array([0.35, 0.05, 0.03])
    u, v = world_to_pixel(cam, p)
    assert np.allclose(pixel_to_plane(cam, u, v, 0.03), p)
    assert np.allclose(pixel_to_plane(cam, 112, 112, 0.0)[:2], [0.3, 0.1])
    # image right is camera x = world direction (cos yaw, sin yaw)
    assert image_angle_to_yaw(cam, 0.0) == pytest.approx(yaw)
    assert image_angle_to_yaw(cam, 90.0) == pytest.approx(yaw + math.pi / 2)
    with pytest.raises(ValueError, match="behind"):
        pixel_to_plane(cam, 112, 112, 0.9)


def test_chain_joins_plans_and_says_where_each_part_starts():
    lim = Limits(np.full(2, 1.0), np.full(2, 4.0), np.full(2, 40.0))
    a, b = np.zeros(2), np.array([0.3, -0.2])
    p1, p2 = plan(a, b, lim, 0.01), plan(b, a, lim, 0.01)
    rest = hold(b, 0.1, 0.01)
    joined, starts = chain(p1, rest, p2)
    assert len(joined.points) == len(p1.points) + len(rest.points) - 1 + len(p2.points) - 1
    assert starts == [0, len(p1.points), len(p1.points) + len(rest.points) - 1]
    assert np.allclose(joined.points[starts[2] - 1], b) and np.allclose(joined.points[-1], a)
    assert joined.duration == pytest.approx(p1.duration + rest.duration + p2.duration)
    with pytest.raises(PlanningError, match="away from where"):
        chain(p1, p1)
