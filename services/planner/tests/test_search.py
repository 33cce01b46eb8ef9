"""The further looks before a pick gives up: they cover the workspace and aim where they say."""

import math

import numpy as np
import pytest

from grasp_bus.messages import CameraModel, Detection
from grasp_planner.search import (
    SAME_PLACE,
    SEARCH_Z,
    camera_over,
    candidate_looks,
    quarter_looks,
)
from grasp_robotics.kinematics import Scara


@pytest.fixture(scope="module")
def world():
    from grasp_sim.world import World

    return World()


@pytest.fixture(scope="module")
def desc(world):
    return world.description()


@pytest.fixture(scope="module")
def kin(desc):
    return Scara.from_description(desc)


def _camera_xy(world, q):
    world.teleport_arm(q)
    return world.camera_pose()[0]


def test_camera_over_puts_the_sims_camera_straight_above_the_point(world, desc, kin):
    q_obs = np.asarray(desc.observation_pose)
    for xy in [(0.3, -0.1), (0.45, 0.12), (0.36, 0.0)]:
        q = camera_over(kin, desc, xy, SEARCH_Z, 0.0, q_obs)
        assert q is not None
        cam = _camera_xy(world, q)
        assert cam[:2] == pytest.approx(xy, abs=1e-6)
    assert camera_over(kin, desc, (2.0, 0.0), SEARCH_Z, 0.0, q_obs) is None  # out of reach


def test_the_quarter_looks_together_see_every_object_centre_of_the_workspace(world, desc, kin):
    """Every centre an object can have lies well inside (0.05 m margin) one look's frame."""
    looks = quarter_looks(kin, desc, np.asarray(desc.observation_pose))
    assert len(looks) == 4
    fovy = math.radians(desc.camera_mount.fovy_deg)
    xmin, xmax, ymin, ymax = desc.workspace
    frames = []
    for lk in looks:
        cam = _camera_xy(world, lk.q)
        half = cam[2] * math.tan(fovy / 2)  # square frame, tool yaw 0: axis-aligned
        frames.append((cam[0], cam[1], half))
    for x in np.linspace(xmin, xmax, 9):
        for y in np.linspace(ymin, ymax, 9):
            assert any(
                abs(x - cx) <= h - 0.05 and abs(y - cy) <= h - 0.05 for cx, cy, h in frames
            ), (x, y)
    # nearest first from where the arm is
    x0, y0, _, _ = kin.fk(np.asarray(desc.observation_pose))
    d = [math.hypot(lk.xy[0] - x0, lk.xy[1] - y0) for lk in looks]
    assert d == sorted(d)


def test_weak_candidates_of_the_target_get_one_look_each(world, desc, kin):
    q_obs = np.asarray(desc.observation_pose)
    world.teleport_arm(q_obs)
    pos, rot = world.camera_pose()
    fx, fy, cx, cy = world.camera_intrinsics()
    cam = CameraModel(
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
        width=224,
        height=224,
        position=[float(v) for v in pos],
        rotation=[float(v) for v in np.ravel(rot)],
    )  # what the sim sends with a frame (grasp_sim.service)
    dets = [
        Detection(label="cylinder", score=0.3, box=[100, 100, 120, 120]),
        Detection(label="cylinder", score=0.2, box=[101, 101, 121, 121]),  # the same place
        Detection(label="toroid", score=0.3, box=[20, 20, 50, 50]),  # not the target
    ]
    seen = []
    looks = candidate_looks(kin, desc, cam, dets, "cylinder", 0.03, q_obs, seen)
    assert len(looks) == 1 and "0.30" in looks[0].describe()
    assert len(seen) == 1
    again = candidate_looks(kin, desc, cam, dets, "cylinder", 0.03, q_obs, seen)
    assert again == []  # within SAME_PLACE of a place already looked at
    assert SAME_PLACE > 0
