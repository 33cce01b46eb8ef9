"""Scene drawing: a pure function of the seed that returns a :class:`SceneSpec`.

``draw_scene(seed, ...)`` takes every random number of a scene from
``np.random.default_rng(seed)`` and nothing else, in a fixed order (gripper, distractors,
placement, yaws, colours, table, lights), so one seed is one scene in every process, and the
same seed gives the same object layout whichever gripper is asked for. grasp_sim.apply puts a
spec into a compiled model; ``World.reset`` is draw + apply.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from grasp_robotics.kinematics import Scara
from grasp_sim.catalogue import (
    DISTRACTORS,
    GRIPPERS,
    LIGHTS,
    MAX_DISTRACTORS,
    OBJECT_CLASSES,
    OBJECT_SPECS,
    TABLE_MATERIALS,
    WORKSPACE,
    min_distance,
)
from grasp_sim.description import reference_kinematics

Vec3 = tuple[float, float, float]
RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class PlacedObject:
    """One object of a scene where it is dropped: centre (x, y) on the table, yaw, colour."""

    name: str
    x: float
    y: float
    yaw: float  # rad, about world z, of the body x axis
    rgba: RGBA


@dataclass(frozen=True)
class LightSpec:
    """One light's placement and colour (pos = workspace centre - 2 m x dir)."""

    name: str
    pos: Vec3
    dir: Vec3
    diffuse: Vec3
    ambient: Vec3
    specular: Vec3


@dataclass(frozen=True)
class SceneSpec:
    """Everything a scene sets: what is on the table, where, how it looks, how it is lit."""

    seed: int
    gripper: str
    objects: tuple[str, ...]  # class objects present, in OBJECT_CLASSES order
    distractors: tuple[str, ...]  # distractors present, in DISTRACTORS order
    placements: tuple[PlacedObject, ...]  # objects then distractors
    table_material: str  # one of catalogue.TABLE_MATERIALS
    table_rgba: RGBA
    lights: tuple[LightSpec, ...]  # catalogue.LIGHTS order

    @property
    def names(self) -> list[str]:
        """Every object in the scene: class objects first, then distractors."""
        return [*self.objects, *self.distractors]


@dataclass
class SceneInfo:
    """What reset() put on the table."""

    seed: int
    gripper: str
    objects: list[str]  # class objects present
    distractors: list[str] = field(default_factory=list)


def _check_args(gripper: str | None, objects, distractors: int | None) -> tuple[list[str], int]:
    if gripper is not None and gripper not in GRIPPERS:
        raise ValueError(f"unknown gripper {gripper!r}; expected one of {GRIPPERS}")
    if isinstance(objects, str):
        objects = [objects]
    wanted = list(OBJECT_CLASSES) if objects is None else list(objects)
    for o in wanted:
        if o not in OBJECT_CLASSES:
            raise ValueError(f"unknown object {o!r}; expected names from {OBJECT_CLASSES}")
    k = 0 if distractors is None else int(distractors)
    if not 0 <= k <= MAX_DISTRACTORS:
        raise ValueError(f"distractors must be in [0, {MAX_DISTRACTORS}], got {distractors}")
    return [o for o in OBJECT_CLASSES if o in wanted], k


def _place(rng: np.random.Generator, names: list[str], kin: Scara) -> list[np.ndarray]:
    """Non-overlapping reachable centres in the workspace (rejection sampling)."""
    xmin, xmax, ymin, ymax = WORKSPACE
    for _ in range(100):
        placed: list[np.ndarray] = []
        for n in names:
            r = OBJECT_SPECS[n].radius
            for _ in range(500):
                p = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
                ok = all(
                    np.linalg.norm(p - q) >= min_distance(r, OBJECT_SPECS[o].radius)
                    for q, o in zip(placed, names, strict=False)
                )
                if ok and kin.reachable(p[0], p[1], 0.2, 0.0):
                    placed.append(p)
                    break
            else:
                break
        if len(placed) == len(names):
            return placed
    raise RuntimeError(f"could not place {names} in workspace {WORKSPACE}")


def random_colour(rng: np.random.Generator) -> RGBA:
    """A saturated random object colour (the scenes' and the hard cases' one draw)."""
    h = rng.uniform(0.0, 1.0)
    s = rng.uniform(0.55, 0.95)
    v = rng.uniform(0.45, 0.95)
    return (*colorsys.hsv_to_rgb(h, s, v), 1.0)


def _override_poses(scene, xy, yaws, poses: dict[str, Sequence[float]] | None) -> None:
    for name, pose in (poses or {}).items():
        if name not in scene:
            raise ValueError(f"pose given for {name!r}, which is not in the scene {scene}")
        if len(pose) != 3 or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose of {name!r} must be finite (x, y, yaw), got {list(pose)}")
        j = scene.index(name)
        xy[j] = np.array(pose[:2], dtype=float)
        yaws[j] = float(pose[2])


def _vec(a) -> tuple[float, ...]:
    return tuple(float(v) for v in a)


def _draw_light(rng: np.random.Generator, key: bool) -> LightSpec:
    xmin, xmax, ymin, ymax = WORKSPACE
    target = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])
    if key:
        # Key light (casts shadows) from the far side of the table, opposite the base,
        # so the arm's shadow falls towards the base, mostly outside the workspace.
        az = rng.uniform(-math.radians(45), math.radians(45))
        el = rng.uniform(math.radians(45), math.radians(70))
    else:  # fill light (no shadows) from anywhere
        az = rng.uniform(-math.pi, math.pi)
        el = rng.uniform(math.radians(40), math.radians(85))
    direction = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    if key:
        diffuse = rng.uniform(0.4, 0.7) * (1 + rng.uniform(-0.1, 0.1, 3))
        ambient = rng.uniform(0.15, 0.3) * np.ones(3)
        specular = rng.uniform(0.05, 0.3) * np.ones(3)
    else:
        diffuse = rng.uniform(0.1, 0.3) * np.ones(3)
        ambient = rng.uniform(0.0, 0.1) * np.ones(3)
        specular = np.zeros(3)
    return LightSpec(
        name=LIGHTS[0] if key else LIGHTS[1],
        pos=_vec(target - 2.0 * direction),
        dir=_vec(direction),
        diffuse=_vec(diffuse),
        ambient=_vec(ambient),
        specular=_vec(specular),
    )


def _draw_appearance(rng: np.random.Generator) -> tuple[str, RGBA, tuple[LightSpec, ...]]:
    material = TABLE_MATERIALS[int(rng.integers(len(TABLE_MATERIALS)))]
    grey = rng.uniform(0.55, 0.9)
    tint = np.clip(grey * (1.0 + rng.uniform(-0.08, 0.08, size=3)), 0.0, 1.0)
    lights = tuple(_draw_light(rng, key=k == 0) for k in range(len(LIGHTS)))
    return material, (*_vec(tint), 1.0), lights


def draw_scene(
    seed: int,
    gripper: str | None = None,
    objects: Sequence[str] | str | None = None,
    distractors: int | None = 0,
    poses: dict[str, Sequence[float]] | None = None,
    *,
    kinematics: Scara | None = None,
) -> SceneSpec:
    """The scene of ``seed``: all randomness from default_rng(seed), identical for identical args.

    ``objects``: the class objects on the table (default all three); ``distractors``: how many
    unknown objects join them (0..MAX_DISTRACTORS). The gripper is drawn from the seed even
    when given, so one seed is one object layout whichever gripper is mounted. ``poses``
    places named objects at (x, y, yaw) instead of their drawn pose (tests use it, e.g. to
    put an object out of reach). ``kinematics`` decides which centres the arm reaches
    (default: the arm's own, description.reference_kinematics()).
    """
    present, k = _check_args(gripper, objects, distractors)
    if kinematics is None:
        kinematics = reference_kinematics()
    seed = int(seed)
    rng = np.random.default_rng(seed)
    drawn_gripper = GRIPPERS[int(rng.integers(len(GRIPPERS)))]
    picked = sorted(int(i) for i in rng.choice(len(DISTRACTORS), size=k, replace=False))
    extra = [DISTRACTORS[i] for i in picked]
    scene = present + extra
    xy = _place(rng, scene, kinematics)
    yaws = rng.uniform(-math.pi, math.pi, size=len(scene))
    colours = [random_colour(rng) for _ in scene]
    _override_poses(scene, xy, yaws, poses)
    material, table_rgba, lights = _draw_appearance(rng)
    placements = tuple(
        PlacedObject(n, float(xy[j][0]), float(xy[j][1]), float(yaws[j]), colours[j])
        for j, n in enumerate(scene)
    )
    return SceneSpec(
        seed=seed,
        gripper=drawn_gripper if gripper is None else gripper,
        objects=tuple(present),
        distractors=tuple(extra),
        placements=placements,
        table_material=material,
        table_rgba=table_rgba,
        lights=lights,
    )
