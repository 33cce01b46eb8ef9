"""Shared fixtures: seeded sim scenes rendered in-process (ground truth from segmentation)."""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

SCENE_SEED = 7  # three objects, no distractors, all well inside the view (checked in tests)


@pytest.fixture(scope="session")
def render_scene():
    """render(seed, distractors=0) -> (rgb, {class: box}) at the observation pose.

    ``render(seed, distractors=k, unknown=True)`` -> (rgb, {class: box}, unknown boxes (M, 4)):
    the distractors' boxes as well (those at least as visible as a counted object).
    """
    from grasp_sim.render import FrameRenderer, mask_box, object_masks
    from grasp_sim.world import OBJECT_CLASSES, World

    world = World()
    world.reset(0)
    renderer = FrameRenderer(world)

    def render(seed, distractors=0, unknown=False):
        world.reset(seed, objects=list(OBJECT_CLASSES), distractors=distractors)
        world.teleport_arm(world.observation_pose())
        g = renderer.snapshot(world, segmentation=True)
        rgb, seg = renderer.render(g), renderer.render_segmentation(g)
        masks = {n: m for n, m in object_masks(world, seg).items() if m.sum() >= 25}
        boxes = {n: np.array(mask_box(m), float) for n, m in masks.items() if n in OBJECT_CLASSES}
        if not unknown:
            return rgb, boxes
        others = [mask_box(m) for n, m in masks.items() if n not in OBJECT_CLASSES]
        return rgb, boxes, np.array(others, float).reshape(-1, 4)

    yield render
    renderer.close()


@pytest.fixture(scope="session")
def observation_camera():
    """The sim's CameraModel at the observation pose: the served verifier reads crops in
    metres (its height and focal length) and needs it with every image (DetectRequest.camera)."""
    import mujoco

    from grasp_sim.world import World

    world = World()
    world.reset(0)
    world.teleport_arm(world.observation_pose())
    mujoco.mj_forward(world.model, world.data)
    return world.camera_model()
