"""The world's fixed facts: names, workspace, joint motion limits, and the object catalogue.

Every object body the models hold (the three classes and a pool of distractors) is an
:class:`ObjectSpec` here, with the builder that adds its geoms to a MuJoCo body. Nothing in
this module is random or depends on a compiled model.

Geom groups: 0 table, 1 objects (visual and collision in one geom), 2 robot visuals,
3 robot collision geoms (hidden by default viewers), 5 sites.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from grasp_bus.messages import ARM_JOINT_NAMES, FRAME_SIZE, GRIPPER_NAMES, OBJECT_NAMES
from grasp_bus.messages import MAX_DISTRACTORS as _CONTRACT_MAX_DISTRACTORS

GRIPPERS = GRIPPER_NAMES  # the names are the contract's (grasp_bus.messages)
OBJECT_CLASSES = OBJECT_NAMES
ARM_JOINTS = ARM_JOINT_NAMES
CAMERA = "gripper_cam"
TABLE_MATERIALS = ("table_flat", "table_gradient", "table_checker", "table_noise")
LIGHTS = ("key", "fill")  # key light casts shadows, fill light does not

ASSETS = Path(__file__).resolve().parent / "assets"
IMAGE_SIZE = (FRAME_SIZE, FRAME_SIZE)  # width, height of gripper_cam frames (the contract's)
TABLE_TOP_Z = 0.0
WORKSPACE = (0.22, 0.50, -0.16, 0.16)  # xmin, xmax, ymin, ymax of object centres
FINGER_CLEARANCE = 0.072  # object centre to any neighbour's edge: room for open fingers
OBJECT_GAP = 0.03  # extra gap between bounding circles of neighbours
PARK_X = -0.70  # parked objects line up along y at this x (camera never looks there)

OBSERVATION_Z = 0.39  # TCP height of the look: sees the whole workspace, and lies inside the
# camera heights the detection dataset is rendered from (grasp_sim.dataset: 0.22-0.40 m)

# Joint motion limits the planner must respect (the servos do not enforce them):
# max velocity, acceleration, jerk.
MOTION_LIMITS = {
    "shoulder": (1.5, 4.0, 20.0),
    "elbow": (2.0, 5.0, 25.0),
    "lift": (0.3, 1.5, 10.0),
    "wrist": (3.0, 8.0, 40.0),
}
_OBJ_FRICTION = (0.8, 0.005, 0.0001)
_ROLLING_FRICTION = (0.8, 0.005, 0.002)  # distractors: condim 6, some rolling resistance


@dataclass(frozen=True)
class ObjectSpec:
    """One object body: its size convention is ObjectState's (see world.ObjectState)."""

    name: str
    kind: str  # class name or "distractor"
    size: tuple[float, ...]
    radius: float  # bounding circle in the table plane
    rest_z: float  # body origin height when resting on the table
    mass: float
    build: Callable[[mujoco.MjsBody, float], None]


def quat_z(a: float) -> list[float]:
    """Wxyz quaternion of a rotation by ``a`` rad about z."""
    return [math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]


def min_distance(r1: float, r2: float) -> float:
    """Centre distance keeping neighbours apart and out of the open fingers' reach."""
    return max(r1 + r2 + OBJECT_GAP, max(r1, r2) + FINGER_CLEARANCE)


def park_position(index: int, spec: ObjectSpec) -> list[float]:
    """Where object number ``index`` of ALL_OBJECTS waits, off the table the camera sees."""
    return [PARK_X, -0.5 + 0.125 * index, spec.rest_z]


def _geom(body: mujoco.MjsBody, name: str, gtype: mujoco.mjtGeom, size, mass: float, **kw):
    g = body.add_geom()
    g.name = name
    g.type = gtype
    g.size = list(size) + [0.0] * (3 - len(size))
    g.mass = mass
    g.contype = 1
    g.conaffinity = 3
    g.group = 1
    g.condim = kw.pop("condim", 3)
    g.friction = list(kw.pop("friction", _OBJ_FRICTION))
    g.rgba = [0.5, 0.5, 0.5, 1.0]
    for k, v in kw.items():
        setattr(g, k, v)
    return g


def _build_cylinder(b, m):
    _geom(b, "cylinder", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.022, 0.03), m)


def _build_box(b, m):
    _geom(b, "parallelepiped", mujoco.mjtGeom.mjGEOM_BOX, (0.035, 0.018, 0.025), m)


def _build_toroid(b, m, n=12, major=0.026, minor=0.009):
    half = major * math.sin(math.pi / n)  # capsule half-length = half chord
    for i in range(n):
        phi = 2 * math.pi * i / n
        g = _geom(b, f"toroid_{i}", mujoco.mjtGeom.mjGEOM_CAPSULE, (minor, half), m / n)
        g.pos = [major * math.cos(phi), major * math.sin(phi), 0.0]
        # capsule axis (local z) along the ring tangent
        tangent = np.array([-math.sin(phi), math.cos(phi), 0.0])
        q = np.zeros(4)
        mujoco.mju_quatZ2Vec(q, tangent)
        g.quat = list(q)


def _build_sphere(b, m):
    _geom(
        b,
        "distractor0",
        mujoco.mjtGeom.mjGEOM_SPHERE,
        (0.02,),
        m,
        condim=6,
        friction=_ROLLING_FRICTION,
    )


def _build_ellipsoid(b, m):
    _geom(
        b,
        "distractor1",
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        (0.032, 0.022, 0.016),
        m,
        condim=6,
        friction=_ROLLING_FRICTION,
    )


def _build_capsule(b, m):
    g = _geom(
        b,
        "distractor2",
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        (0.014, 0.03),
        m,
        condim=6,
        friction=_ROLLING_FRICTION,
    )
    g.quat = [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]  # axis along body x


def _build_cross(b, m):
    _geom(b, "distractor3_0", mujoco.mjtGeom.mjGEOM_BOX, (0.03, 0.008, 0.012), m / 2)
    _geom(b, "distractor3_1", mujoco.mjtGeom.mjGEOM_BOX, (0.008, 0.03, 0.012), m / 2)


def _build_hex(b, m, circ=0.025, half_h=0.02):
    for i in range(3):
        g = _geom(
            b,
            f"distractor4_{i}",
            mujoco.mjtGeom.mjGEOM_BOX,
            (circ / 2, circ * math.sqrt(3) / 2, half_h),
            m / 3,
        )
        g.quat = quat_z(i * math.pi / 3)


def _build_disc(b, m):
    _geom(b, "distractor5", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.032, 0.007), m)


OBJECT_SPECS: dict[str, ObjectSpec] = {
    s.name: s
    for s in (
        ObjectSpec("cylinder", "cylinder", (0.022, 0.06), 0.022, 0.03, 0.08, _build_cylinder),
        ObjectSpec(
            "parallelepiped",
            "parallelepiped",
            (0.07, 0.036, 0.05),
            math.hypot(0.035, 0.018),
            0.025,
            0.09,
            _build_box,
        ),
        ObjectSpec("toroid", "toroid", (0.026, 0.009), 0.035, 0.009, 0.06, _build_toroid),
        ObjectSpec(
            "distractor0", "distractor", (0.04, 0.04, 0.04), 0.02, 0.02, 0.05, _build_sphere
        ),
        ObjectSpec(
            "distractor1", "distractor", (0.064, 0.044, 0.032), 0.032, 0.016, 0.05, _build_ellipsoid
        ),
        ObjectSpec(
            "distractor2", "distractor", (0.088, 0.028, 0.028), 0.044, 0.014, 0.05, _build_capsule
        ),
        ObjectSpec(
            "distractor3",
            "distractor",
            (0.06, 0.06, 0.024),
            math.hypot(0.03, 0.008),
            0.012,
            0.06,
            _build_cross,
        ),
        ObjectSpec(
            "distractor4",
            "distractor",
            (0.05, 0.025 * math.sqrt(3), 0.04),
            0.025,
            0.02,
            0.07,
            _build_hex,
        ),
        # a flat disc (a puck): seen from above, a cylinder is a disc too (issue 15)
        ObjectSpec("distractor5", "distractor", (0.032, 0.014), 0.032, 0.007, 0.04, _build_disc),
    )
}
DISTRACTORS = tuple(n for n, s in OBJECT_SPECS.items() if s.kind == "distractor")
ALL_OBJECTS = OBJECT_CLASSES + DISTRACTORS
# The most distractors one scene can hold: each is a distinct body of the pool above.
# (grasp_bus.messages.ResetRequest accepts 0..8; the sim refuses more than this.)
MAX_DISTRACTORS = _CONTRACT_MAX_DISTRACTORS  # the limit is the contract's (grasp_bus.messages)
if len(DISTRACTORS) != MAX_DISTRACTORS:
    raise RuntimeError(
        f"the catalogue has {len(DISTRACTORS)} distractors, the contract {MAX_DISTRACTORS}"
    )
