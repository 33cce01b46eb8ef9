"""Offscreen rendering of the gripper camera: RGB frames and per-geom segmentation.

MuJoCo's GL contexts belong to the thread that made them, so one FrameRenderer is made and
used by one thread. ``snapshot()`` copies the world into the renderer's scene (cheap, done
under the world lock); ``render()`` rasterises it (slow, done without the lock).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from grasp_sim.world import CAMERA, IMAGE_SIZE, World  # noqa: E402

DEFAULT_SIZE = IMAGE_SIZE[0]  # square frames


class FrameRenderer:
    """RGB and segmentation renderers for both gripper models of a World."""

    def __init__(self, world: World, width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE) -> None:
        self.width, self.height = width, height
        for m in world.models.values():  # the offscreen buffer is sized for IMAGE_SIZE in the MJCF
            m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
            m.vis.global_.offheight = max(m.vis.global_.offheight, height)
        self._rgb = {g: mujoco.Renderer(m, height, width) for g, m in world.models.items()}
        self._seg: dict[str, mujoco.Renderer] = {}
        self._models = world.models

    def _seg_renderer(self, gripper: str) -> mujoco.Renderer:
        r = self._seg.get(gripper)
        if r is None:
            r = mujoco.Renderer(self._models[gripper], self.height, self.width)
            r.enable_segmentation_rendering()
            self._seg[gripper] = r
        return r

    def snapshot(self, world: World, segmentation: bool = False) -> str:
        """Copy the world's current state into the scene(s); returns the gripper key."""
        g = world.gripper
        self._rgb[g].update_scene(world.data, camera=CAMERA)
        if segmentation:
            self._seg_renderer(g).update_scene(world.data, camera=CAMERA)
        return g

    def render(self, gripper: str) -> np.ndarray:
        """Rasterise the last snapshot to an (H, W, 3) uint8 RGB array."""
        return self._rgb[gripper].render().copy()

    def render_segmentation(self, gripper: str) -> np.ndarray:
        """Rasterise the last snapshot to (H, W) int32 geom ids, -1 where no geom is seen."""
        seg = self._seg_renderer(gripper).render()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def render_segmentation_wide(self, world: World, zoom_out: int = 2) -> np.ndarray:
        """Segmentation of the current state from the same camera with ``zoom_out`` x the view.

        The focal length is divided by ``zoom_out``, so the real frame is the central
        1/zoom_out of this image: comparing an object's pixels inside that region with all of
        its pixels gives how much of it the frame cuts off (truncation, as KITTI defines it).
        """
        m = self._models[world.gripper]
        cam = m.camera(CAMERA).id
        fovy = float(m.cam_fovy[cam])
        m.cam_fovy[cam] = float(np.degrees(2 * np.arctan(zoom_out * np.tan(np.radians(fovy) / 2))))
        try:
            self._seg_renderer(world.gripper).update_scene(world.data, camera=CAMERA)
            return self.render_segmentation(world.gripper)
        finally:
            m.cam_fovy[cam] = fovy

    def close(self) -> None:
        """Free the GL contexts."""
        for r in [*self._rgb.values(), *self._seg.values()]:
            r.close()


def object_masks(world: World, geom_ids: np.ndarray) -> dict[str, np.ndarray]:
    """Boolean visible mask of every scene object, from a segmentation render."""
    names = {}
    for gid in np.unique(geom_ids):
        if gid >= 0:
            name = world.object_of_geom(int(gid))
            if name is not None:
                names.setdefault(name, []).append(gid)
    return {n: np.isin(geom_ids, ids) for n, ids in names.items()}


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """Tight box (x1, y1, x2, y2) in pixel-edge coordinates of a mask, None if empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)
