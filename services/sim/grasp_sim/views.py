"""What one detection image shows: its scene, the camera pose, and how much the frame cuts.

Shared by the dataset generator (grasp_sim.dataset) and the hard cases (grasp_sim.hard).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasp_robotics.kinematics import Scara
from grasp_sim.render import FrameRenderer, object_masks
from grasp_sim.scene import SceneSpec
from grasp_sim.world import OBJECT_CLASSES, World

WIDE_ZOOM = 2  # the truncation render sees twice the frame's field of view
DEFAULT_MAX_DISTRACTORS = 2  # also what datasets whose summary.json does not say it used


def truncations(
    world: World, renderer: FrameRenderer, names: list[str], size: int
) -> dict[str, float]:
    """Fraction of each named object that lies outside the frame (0 = fully in view).

    From a segmentation render with twice the field of view (render_segmentation_wide): the
    frame is its central half. Occlusion by other objects is the same in both, so the ratio
    measures only the cut by the image border. An object seen only in the frame (tiny in the
    wide render) gets 0.
    """
    seg = renderer.render_segmentation_wide(world, WIDE_ZOOM)
    masks = object_masks(world, seg)
    lo = (size - size // WIDE_ZOOM) // 2
    hi = lo + size // WIDE_ZOOM
    out = {}
    for n in names:
        m = masks.get(n)
        total = int(m.sum()) if m is not None else 0
        if total == 0:
            out[n] = 0.0
            continue
        inside = int(m[lo:hi, lo:hi].sum())
        out[n] = round(1.0 - inside / total, 4)
    return out


def scene_seed(seed: int, index: int) -> int:
    """The scene seed of image ``index`` of a dataset made with ``seed`` (stable, documented)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def camera_pose(
    world: World, kin: Scara, rng: np.random.Generator, height: tuple[float, float], spread: float
) -> np.ndarray:
    """An arm pose near the observation pose: TCP moved by up to ``spread`` m, new height, yaw."""
    x0, y0, _, _ = kin.fk(world.observation_pose())
    for _ in range(20):
        x = x0 + rng.uniform(-spread, spread)
        y = y0 + rng.uniform(-spread, spread)
        z = rng.uniform(*height)
        yaw = rng.uniform(-np.pi, np.pi)
        try:
            return kin.ik(x, y, z, yaw)
        except ValueError:
            continue
    return world.observation_pose()


def render_view(
    world: World, renderer: FrameRenderer, q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Put the arm at ``q`` and render RGB and segmentation."""
    world.teleport_arm(q)
    g = renderer.snapshot(world, segmentation=True)
    return renderer.render(g), renderer.render_segmentation(g)


@dataclass(frozen=True)
class DetectionView:
    """One detection image before rendering: its scene and the arm pose it is seen from."""

    scene: SceneSpec
    arm_q: np.ndarray


def draw_detection_view(
    world: World,
    seed: int,
    distractor_p: float = 0.3,
    max_distractors: int = DEFAULT_MAX_DISTRACTORS,
    distractors: int | None = None,
) -> DetectionView:
    """The scene and camera pose of the detection image whose scene seed is ``seed``.

    A pure function of its arguments: which classes are present (each with p 0.85, at least
    one), how many distractors (with p ``distractor_p``, 1..``max_distractors``) and the camera
    pose come from ``default_rng(seed)``; the scene itself is scene.draw_scene(seed, ...),
    with its own generator. ``distractors``, when a dataset record already gives the count,
    is used instead of the drawn one; every draw is still made, so the rest is the same.
    """
    rng = np.random.default_rng(seed)
    present = [c for c in OBJECT_CLASSES if rng.random() < 0.85] or [
        str(rng.choice(OBJECT_CLASSES))
    ]
    if distractors is None:
        k = int(rng.integers(1, max_distractors + 1)) if rng.random() < distractor_p else 0
    else:
        k = int(distractors)
        rng.random()  # the draw that decides whether the scene has distractors
        if k:
            rng.integers(1, max_distractors + 1)  # the draw of their count
    scene = world.draw(seed, objects=present, distractors=k)
    q = camera_pose(world, world.kinematics(), rng, (0.22, 0.40), 0.04)
    return DetectionView(scene=scene, arm_q=q)
