"""Look again before giving up: when the target is not seen, look from further poses.

From the observation pose the camera sees the whole workspace, but from one viewpoint: an
object can be missed there (low contrast, shadow, a look-alike nearby) and found from
another. Before the detect stage fails, the planner looks

1. from above each weak candidate of the target's class (score below the pick's threshold,
   down to ``CANDIDATE_SCORE``), strongest first, and
2. from ``SEARCH_Z`` over the centre of each quarter of the workspace: together these views
   cover the workspace (each sees about +-0.17 m around its centre), nearest first.

A weak candidate found on the way is looked at next. The first frame in which the target
scores at least the pick's threshold ends the search; otherwise the failure lists every
place looked from. The poses are pure functions here; grasp_planner.pick runs the looks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grasp_bus.messages import CameraModel, Detection, RobotDescription
from grasp_planner.camera import pixel_to_plane
from grasp_planner.decisions import REFINE_Z, camera_over
from grasp_robotics.kinematics import Scara

SEARCH_Z = 0.25  # TCP height of the workspace-quarter looks (camera ~0.30 m above the table)
CANDIDATE_SCORE = 0.05  # weakest detection of the target's class worth a closer look
MAX_LOOKS = 7  # looks after the first: up to 3 candidates and the 4 quarters
SAME_PLACE = 0.03  # m: a candidate this close to one already looked at is not looked at again


@dataclass(frozen=True)
class Look:
    """One extra viewpoint: why (a candidate or a workspace quarter), where, and the arm pose."""

    reason: str
    xy: tuple[float, float]
    q: np.ndarray

    def describe(self) -> str:
        """How the failure message names this look."""
        return f"{self.reason} at ({self.xy[0]:.2f}, {self.xy[1]:.2f})"


def quarter_looks(kin: Scara, desc: RobotDescription, q_ref: np.ndarray) -> list[Look]:
    """One look over the centre of each quarter of the workspace, nearest to ``q_ref`` first."""
    xmin, xmax, ymin, ymax = desc.workspace
    x0, y0, _, yaw = kin.fk(q_ref)
    looks = []
    for fx in (0.25, 0.75):
        for fy in (0.25, 0.75):
            xy = (xmin + fx * (xmax - xmin), ymin + fy * (ymax - ymin))
            q = camera_over(kin, desc, xy, SEARCH_Z, yaw, q_ref)
            if q is not None:
                looks.append(Look("over the workspace quarter", xy, q))
    return sorted(looks, key=lambda lk: math.hypot(lk.xy[0] - x0, lk.xy[1] - y0))


def candidate_looks(
    kin: Scara,
    desc: RobotDescription,
    camera: CameraModel,
    dets: list[Detection],
    name: str,
    z_obj: float,
    q_ref: np.ndarray,
    seen: list[tuple[float, float]],
) -> list[Look]:
    """A look from above each weak ``name`` detection not yet looked at, strongest first."""
    _, _, _, yaw = kin.fk(q_ref)
    looks = []
    for d in sorted(dets, key=lambda d: -d.score):
        if d.label != name:
            continue
        u, v = (d.box[0] + d.box[2]) / 2, (d.box[1] + d.box[3]) / 2
        xy = tuple(float(c) for c in pixel_to_plane(camera, u, v, z_obj)[:2])
        if any(math.hypot(xy[0] - a, xy[1] - b) < SAME_PLACE for a, b in seen):
            continue
        q = camera_over(kin, desc, xy, REFINE_Z, yaw, q_ref)
        if q is not None:
            seen.append(xy)
            looks.append(Look(f"above a weak {name} ({d.score:.2f})", xy, q))
    return looks
