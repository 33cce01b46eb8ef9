"""The pick's decisions without a bus: which detection, where it is, which arm poses."""

import math

import numpy as np
import pytest

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import CameraModel, Detection
from grasp_planner.decisions import (
    above_pose,
    box_on_table,
    choose,
    grasp_and_lift,
    look_pose,
)
from grasp_robotics.grasping import APPROACH_Z, LIFT, grasp_height
from grasp_robotics.kinematics import Scara


@pytest.fixture(scope="module")
def params():
    from grasp_sim.world import World

    return World().description()


@pytest.fixture(scope="module")
def kin(params):
    return Scara.from_description(params)


def _det(label, score, cx, cy, half=10.0):
    return Detection(label=label, score=score, box=[cx - half, cy - half, cx + half, cy + half])


def test_choose_takes_the_best_of_the_named_class_above_the_score_floor():
    dets = [_det("toroid", 0.99, 50, 50), _det("cylinder", 0.6, 100, 100)]
    dets.append(_det("cylinder", 0.9, 150, 150))
    dets.append(_det("cylinder", 0.4, 10, 10))
    assert choose(dets, "cylinder").score == 0.9


def test_choose_near_a_pixel_takes_the_closest_not_the_best():
    dets = [_det("cylinder", 0.99, 20, 20), _det("cylinder", 0.6, 110, 105)]
    assert choose(dets, "cylinder", near=(112.0, 112.0)).score == 0.6


def test_choose_with_nothing_usable_says_what_was_seen():
    with pytest.raises(BusError) as e:
        choose([_det("toroid", 0.95, 50, 50), _det("cylinder", 0.3, 9, 9)], "cylinder")
    assert e.value.code == ErrorCode.NOT_FOUND
    assert "no cylinder in view" in e.value.message and "toroid 0.95" in e.value.message


def test_box_on_table_inverts_a_straight_down_camera():
    # camera 0.5 m above the origin looking down (-z), image +x = world +x, image up = world +y
    cam = CameraModel(
        fx=200.0,
        fy=200.0,
        cx=112.0,
        cy=112.0,
        width=224,
        height=224,
        position=[0.3, 0.1, 0.5],
        rotation=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    )
    xy = box_on_table(cam, _det("cylinder", 0.9, 112, 112), 0.0)
    assert np.allclose(xy, [0.3, 0.1], atol=1e-9)
    xy = box_on_table(cam, _det("cylinder", 0.9, 152, 112), 0.0)  # 40 px right = 0.1 m at 0.5 m
    assert np.allclose(xy, [0.4, 0.1], atol=1e-9)


def test_poses_above_grasp_and_lift_stack_vertically(params, kin):
    q_obs = np.asarray(params.observation_pose, dtype=float)
    xy = np.array([0.35, 0.05])
    q_above = above_pose(kin, params, "parallelepiped", xy, math.radians(30), q_obs)
    x, y, z, _ = kin.fk(q_above)
    assert np.allclose([x, y, z], [0.35, 0.05, APPROACH_Z], atol=1e-6)
    q_grasp, q_lift = grasp_and_lift(params, q_above)
    assert np.allclose(q_grasp[[0, 1, 3]], q_above[[0, 1, 3]]) and np.allclose(
        q_lift[[0, 1, 3]], q_above[[0, 1, 3]]
    )
    assert kin.fk(q_grasp)[2] == pytest.approx(grasp_height(params), abs=1e-6)
    assert kin.fk(q_lift)[2] == pytest.approx(grasp_height(params) + LIFT, abs=1e-6)


def test_an_object_out_of_reach_is_refused_before_any_motion(params, kin):
    q_obs = np.asarray(params.observation_pose, dtype=float)
    with pytest.raises(BusError) as e:
        above_pose(kin, params, "cylinder", np.array([0.9, 0.0]), None, q_obs)
    assert e.value.code == ErrorCode.OUT_OF_LIMITS and "out of reach" in e.value.message


def test_look_pose_puts_the_camera_over_the_object(params, kin):
    q_obs = np.asarray(params.observation_pose, dtype=float)
    xy = np.array([0.35, -0.05])
    q_above = above_pose(kin, params, "toroid", xy, None, q_obs)
    q_look = look_pose(kin, params, xy, q_above)
    assert q_look is not None
    x, y, _, yaw = kin.fk(q_look)
    off = np.asarray(params.camera_mount.offset_tool, dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    cam_xy = np.array([x, y]) + [c * off[0] - s * off[1], s * off[0] + c * off[1]]
    assert np.allclose(cam_xy, xy, atol=1e-6)
