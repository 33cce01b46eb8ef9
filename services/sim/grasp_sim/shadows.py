"""Cast shadows in a rendered view: the gripper's casters, shaded shares, bare-shadow boxes.

The arm_shadow hard case (grasp_sim.hard) aims the key light with these, and detection
datasets record ``shadow_boxes`` with them (background bait for the verifier). Each compares
the view with the same view rendered with the key light's shadows off.
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from grasp_sim.render import FrameRenderer, object_masks
from grasp_sim.world import World


def gripper_geoms(world: World) -> list[int]:
    """Geoms of the mounted gripper's subtree (palm, fingers, camera housing): shadow casters."""
    m = world.model
    root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper")

    def under(b: int) -> bool:
        while b > 0:
            if b == root:
                return True
            b = int(m.body_parentid[b])
        return False

    visible = (m.geom_group < 3) & (m.geom_rgba[:, 3] > 0)  # groups the renderer draws
    return [g for g in range(m.ngeom) if visible[g] and under(int(m.geom_bodyid[g]))]


def shadow_point(world: World, g: int, local: np.ndarray, d: np.ndarray, h: float) -> np.ndarray:
    """Where the directional light ``d`` throws point ``local`` of geom ``g`` on the plane z = h."""
    p = world.data.geom_xpos[g] + world.data.geom_xmat[g].reshape(3, 3) @ local
    return p + d * (h - p[2]) / d[2]


def _flat_render(world: World, renderer: FrameRenderer) -> np.ndarray:
    """The current view rendered again with the key light's shadows off (then on again)."""
    m = world.model
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_LIGHT, "key")
    old = int(m.light_castshadow[key])
    m.light_castshadow[key] = 0
    try:
        return renderer.render(renderer.snapshot(world))
    finally:
        m.light_castshadow[key] = old


def shaded(world: World, renderer: FrameRenderer, subject: str) -> float:
    """Share of ``subject``'s visible pixels that the key light's shadows darken by > 20 %.

    Renders again with the key light's shadows off: a pixel is shaded where its brightness
    with shadows is below 0.8 of that without.
    """
    g = renderer.snapshot(world, segmentation=True)
    mask = object_masks(world, renderer.render_segmentation(g)).get(subject)
    if mask is None or not mask.any():
        return 0.0
    lit = renderer.render(g).astype(float).sum(axis=2)
    flat = _flat_render(world, renderer).astype(float).sum(axis=2)
    dark = lit[mask] < 0.8 * flat[mask]
    return round(float(dark.mean()), 4)


def shadow_boxes(
    world: World,
    renderer: FrameRenderer,
    rgb: np.ndarray,
    seg: np.ndarray,
    rng: np.random.Generator,
    most: int = 4,
) -> list[list[float]]:
    """Object-sized boxes on cast shadows where no object is: background bait for the verifier.

    The shadow mask is where ``rgb`` (the current view) is darker than 0.8 of the view with
    the key light's shadows off, on pixels no scene object covers; of each shadow blob of at
    least 100 pixels a box is kept: the blob's own if it is at most 80 px a side, else a
    square of 16-60 px around one of its pixels that is at least 60 % shadow. At most
    ``most`` boxes (x1, y1, x2, y2), largest blobs first.
    """
    lit = rgb.astype(float).sum(axis=2)
    flat = _flat_render(world, renderer).astype(float).sum(axis=2)
    on_object = np.zeros(seg.shape, bool)
    for m in object_masks(world, seg).values():
        on_object |= m
    mask = (lit < 0.8 * flat) & ~on_object
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    order = sorted(range(1, n), key=lambda k: -int(stats[k, cv2.CC_STAT_AREA]))
    h, w = mask.shape
    out: list[list[float]] = []
    for k in order:
        if len(out) >= most or stats[k, cv2.CC_STAT_AREA] < 100:
            break
        x, y, bw, bh = (int(v) for v in stats[k, :4])
        if bw <= 80 and bh <= 80:
            out.append([float(x), float(y), float(x + bw), float(y + bh)])
            continue
        ys, xs = np.nonzero(lab == k)
        for _ in range(10):
            j = int(rng.integers(len(xs)))
            r = rng.uniform(8, 30)
            x1, y1 = max(xs[j] - r, 0.0), max(ys[j] - r, 0.0)
            x2, y2 = min(xs[j] + r, float(w)), min(ys[j] + r, float(h))
            if mask[int(y1) : int(y2), int(x1) : int(x2)].mean() >= 0.6:
                out.append([float(x1), float(y1), float(x2), float(y2)])
                break
    return out
