"""Shared fixtures: seeded sim scenes rendered in-process (ground truth from segmentation)."""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

SCENE_SEED = 7  # three objects, no distractors, all well inside the view (checked in tests)


@pytest.fixture(scope="session")
def render_scene():
    """render(seed, distractors=0) -> (rgb, {class: box}) at the observation pose."""
    from grasp_sim.render import FrameRenderer, mask_box, object_masks
    from grasp_sim.world import OBJECT_CLASSES, World

    world = World()
    world.reset(0)
    renderer = FrameRenderer(world)

    def render(seed, distractors=0):
        world.reset(seed, objects=list(OBJECT_CLASSES), distractors=distractors)
        world.teleport_arm(world.observation_pose())
        g = renderer.snapshot(world, segmentation=True)
        rgb, seg = renderer.render(g), renderer.render_segmentation(g)
        boxes = {
            n: np.array(mask_box(m), float)
            for n, m in object_masks(world, seg).items()
            if n in OBJECT_CLASSES and m.sum() >= 25
        }
        return rgb, boxes

    yield render
    renderer.close()
