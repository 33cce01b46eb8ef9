"""Hard cases for the detector (issue 15): scenes built so that one object, the subject, is hard.

Each case is a pure function of its scene seed (all randomness from
``default_rng([seed, 15])`` and the scene draw of ``seed``), given the world and a renderer
(the cut cases search the camera offset with truncation renders):

- ``low_contrast``: the subject is painted a pale colour within 6-15 % of the table's
  brightness.
- ``deep_shadow``: a low, strong key light, almost no ambient or fill light, and the subject
  put next to a tall object on the side its shadow falls.
- ``discs``: a cylinder seen from straight above (a disc) among unknown discs and spheres.
- ``occluded``: the subject touches a taller object that stands between it and a low camera,
  so the occluder's top leans over part of the subject (which the frame cuts by <= 25 %).
  (The camera is 6-12 cm beyond the occluder; of 12 poses the one hiding most is kept.)
- ``cut_25_50`` / ``cut_50_75``: the camera is moved so that the frame cuts the subject by
  that fraction (the dataset's truncation measure).
- ``arm_shadow``: the scene's own lights, and the arm placed so that the shadow of a part
  of the gripper (palm, finger, camera housing) falls on the subject's top: the sharp
  patch under which two whole cylinders went unseen on fresh seed 220000.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace

import numpy as np

from grasp_sim.catalogue import DISTRACTORS, OBJECT_SPECS, WORKSPACE, min_distance
from grasp_sim.render import FrameRenderer, object_masks
from grasp_sim.scene import LightSpec, PlacedObject, SceneSpec, random_colour
from grasp_sim.shadows import gripper_geoms, shaded, shadow_point
from grasp_sim.views import DetectionView, truncations
from grasp_sim.world import OBJECT_CLASSES, World

HARD_CASES = (
    "low_contrast",
    "deep_shadow",
    "discs",
    "occluded",
    "cut_25_50",
    "cut_50_75",
    "arm_shadow",
)
CUT_RANGES = {"cut_25_50": (0.25, 0.5), "cut_50_75": (0.5, 0.75)}
ROUND_UNKNOWNS = ("distractor0", "distractor4", "distractor5")  # sphere, hex prism, disc
HEIGHTS = {"cylinder": 0.06, "parallelepiped": 0.05, "toroid": 0.018}


@dataclass(frozen=True)
class HardView:
    """A hard-case image before rendering: the view, its case, and the object it is about."""

    case: str
    subject: str
    view: DetectionView
    occluder: str | None = None


def _fits(p: np.ndarray, name: str, placed: dict[str, np.ndarray], world: World) -> bool:
    xmin, xmax, ymin, ymax = WORKSPACE
    if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
        return False
    r = OBJECT_SPECS[name].radius
    for o, q in placed.items():
        if np.linalg.norm(p - q) < min_distance(r, OBJECT_SPECS[o].radius):
            return False
    return world.kinematics().reachable(float(p[0]), float(p[1]), 0.2, 0.0)


def _scatter(
    rng: np.random.Generator, names: list[str], placed: dict[str, np.ndarray], world: World
) -> dict[str, np.ndarray]:
    """Add ``names`` at free random spots; one that finds no room after 200 tries is left out."""
    xmin, xmax, ymin, ymax = WORKSPACE
    out = dict(placed)
    for n in names:
        for _ in range(200):
            p = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
            if _fits(p, n, out, world):
                out[n] = p
                break
    return out


def _pair(
    rng: np.random.Generator, anchor: str, other: str, world: World, gap: tuple[float, float]
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``anchor`` at a random spot and ``other`` beside it, centres ``r1 + r2 + gap`` apart.

    Returns the two centres and the unit vector from anchor to other.
    """
    xmin, xmax, ymin, ymax = WORKSPACE
    kin = world.kinematics()
    for _ in range(500):
        a = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        t = rng.uniform(-math.pi, math.pi)
        u = np.array([math.cos(t), math.sin(t)])
        d = OBJECT_SPECS[anchor].radius + OBJECT_SPECS[other].radius + rng.uniform(*gap)
        b = a + d * u
        ok = all(xmin <= p[0] <= xmax and ymin <= p[1] <= ymax for p in (a, b))
        if ok and all(kin.reachable(float(p[0]), float(p[1]), 0.2, 0.0) for p in (a, b)):
            return {anchor: a, other: b}, u
    raise RuntimeError(f"no room for {anchor} beside {other}")


def _spec(base: SceneSpec, rng: np.random.Generator, xy: dict[str, np.ndarray]) -> SceneSpec:
    """``base``'s look (table, lights, gripper) with these objects at these centres."""
    objects = [n for n in OBJECT_CLASSES if n in xy]
    extra = [n for n in DISTRACTORS if n in xy]
    old = {p.name: p for p in base.placements}
    placements = []
    for n in objects + extra:
        rgba = old[n].rgba if n in old else random_colour(rng)
        yaw = old[n].yaw if n in old else float(rng.uniform(-math.pi, math.pi))
        placements.append(PlacedObject(n, float(xy[n][0]), float(xy[n][1]), yaw, rgba))
    return replace(
        base, objects=tuple(objects), distractors=tuple(extra), placements=tuple(placements)
    )


def _others(rng: np.random.Generator, subject: str, p: float = 0.7) -> list[str]:
    return [c for c in OBJECT_CLASSES if c != subject and rng.random() < p]


def _look_at(world: World, x: float, y: float, z: float, yaw: float) -> np.ndarray | None:
    """Arm q that puts the camera (not the TCP) over (x, y), TCP at height z; None if unreachable."""
    kin = world.kinematics()
    tx, ty = x, y
    for _ in range(3):  # the camera sits off the TCP axis: correct by the measured offset
        try:
            q = kin.ik(tx, ty, z, yaw)
        except ValueError:
            return None
        world.teleport_arm(q)
        cam, _ = world.camera_pose()
        tx, ty = tx + (x - cam[0]), ty + (y - cam[1])
    try:
        return kin.ik(tx, ty, z, yaw)
    except ValueError:
        return None


def _near(world: World, rng, spec: SceneSpec, name: str, spread: float = 0.04) -> np.ndarray:
    """A camera pose over ``name`` (up to ``spread`` m off), at a random height and yaw."""
    world.apply(spec)  # the camera's offset from the TCP is measured with this gripper
    c = next(np.array([p.x, p.y]) for p in spec.placements if p.name == name)
    for _ in range(20):
        x, y = c + rng.uniform(-spread, spread, 2)
        q = _look_at(world, float(x), float(y), rng.uniform(0.22, 0.40), rng.uniform(-3, 3))
        if q is not None:
            return q
    return world.observation_pose()


def _low_contrast(world: World, rng, seed: int, subject: str) -> HardView:
    base = world.draw(seed, objects=[subject, *_others(rng, subject)], distractors=0)
    grey = float(np.mean(base.table_rgba[:3]))
    v = float(np.clip(grey * (1 + rng.choice([-1, 1]) * rng.uniform(0.06, 0.15)), 0.0, 1.0))
    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.05, 0.35), v)
    placements = tuple(
        replace(p, rgba=(r, g, b, 1.0)) if p.name == subject else p for p in base.placements
    )
    spec = replace(base, placements=placements)
    q = _near(world, rng, spec, subject)
    return HardView("low_contrast", subject, DetectionView(spec, q))


def _shadow_lights(rng: np.random.Generator) -> tuple[tuple[LightSpec, LightSpec], np.ndarray]:
    """A low strong key light, a near-black fill; and the shadows' direction on the table."""
    xmin, xmax, ymin, ymax = WORKSPACE
    target = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])
    az = rng.uniform(-math.radians(45), math.radians(45))
    el = rng.uniform(math.radians(20), math.radians(32))
    d = -np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def light(name, direction, diffuse, ambient, specular):
        return LightSpec(
            name,
            tuple(float(v) for v in target - 2.0 * direction),
            tuple(float(v) for v in direction),
            (diffuse,) * 3,
            (ambient,) * 3,
            (specular,) * 3,
        )

    key = light("key", d, rng.uniform(0.75, 0.95), rng.uniform(0.0, 0.04), 0.1)
    fill_d = -np.array([0.0, 0.0, 1.0])
    fill = light("fill", fill_d, rng.uniform(0.0, 0.05), 0.0, 0.0)
    shadow = d[:2] / np.linalg.norm(d[:2])
    return (key, fill), shadow


def _deep_shadow(world: World, rng, seed: int, subject: str) -> HardView:
    occluder = "parallelepiped" if subject == "cylinder" else "cylinder"
    lights, shadow = _shadow_lights(rng)
    rest = [c for c in _others(rng, subject, 0.5) if c != occluder]
    base = world.draw(seed, objects=[subject, occluder, *rest], distractors=0)
    xmin, xmax, ymin, ymax = WORKSPACE
    for _ in range(500):
        a = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        dist = min_distance(OBJECT_SPECS[occluder].radius, OBJECT_SPECS[subject].radius)
        b = a + (dist + rng.uniform(0.0, 0.01)) * shadow
        if _fits(a, occluder, {}, world) and _fits(b, subject, {occluder: a}, world):
            break
    else:
        raise RuntimeError("no room for a shadowed pair")
    xy = _scatter(rng, rest, {occluder: a, subject: b}, world)
    spec = replace(_spec(base, rng, xy), lights=lights)
    q = _near(world, rng, spec, subject)
    return HardView("deep_shadow", subject, DetectionView(spec, q), occluder)


def _arm_shadow(world: World, renderer: FrameRenderer, rng, seed: int, subject: str) -> HardView:
    """The scene's own key light, and the arm placed so a gripper part shades the subject's top.

    A random point of a random visible gripper geom (palm, finger, camera housing) and a
    random point within 0.8 radius of the subject's top centre: the tool is moved (four
    corrections, like ``_look_at``) until the light throws the one onto the other. Of 12 such
    poses (random low height, yaw, geom) the kept one has the frame cut the subject by at
    most 25 % and the share of it shaded (``shaded``) nearest one half: a patch, not a blanket.
    (Where no pose keeps the subject in view, the camera looks at it as in ``_near``.)
    """
    base = world.draw(seed, objects=[subject, *_others(rng, subject)], distractors=0)
    world.apply(base)
    d = np.asarray(base.lights[0].dir, dtype=float)
    d = d / np.linalg.norm(d)
    p = next(o for o in base.placements if o.name == subject)
    kin = world.kinematics()
    geoms = gripper_geoms(world)
    best, best_key = world.observation_pose(), (math.inf, 0.0)
    for _ in range(12):
        g = int(rng.choice(geoms))
        local = rng.uniform(-0.5, 0.5, 3) * world.model.geom_size[g]
        r = OBJECT_SPECS[subject].radius * 0.8 * math.sqrt(rng.uniform())
        t = rng.uniform(-math.pi, math.pi)
        top = np.array([p.x + r * math.cos(t), p.y + r * math.sin(t)])
        z, yaw = rng.uniform(0.22, 0.30), rng.uniform(-3, 3)
        tx, ty = float(top[0]), float(top[1])
        q = None
        for _ in range(4):
            try:
                q = kin.ik(tx, ty, z, yaw)
            except ValueError:
                q = None
                break
            world.teleport_arm(q)
            hit = shadow_point(world, g, local, d, HEIGHTS[subject])
            tx, ty = tx + float(top[0] - hit[0]), ty + float(top[1] - hit[1])
        if q is None:
            continue
        cut = truncations(world, renderer, [subject], renderer.height)[subject]
        dark = shaded(world, renderer, subject) if cut <= 0.25 else 0.0
        key = (max(cut - 0.25, 0.0), abs(dark - 0.45))  # in view, then half shaded
        if key < best_key:
            best, best_key = q, key
    if best_key[0] > 0:  # a low key light throws the gripper's shadow out of view: look anyway
        best = _near(world, rng, base, subject)
    return HardView("arm_shadow", subject, DetectionView(base, best))


def _discs(world: World, rng, seed: int, subject: str) -> HardView:
    subject = "cylinder"
    unknown = [n for n in ROUND_UNKNOWNS if n == "distractor5" or rng.random() < 0.7]
    others = _others(rng, subject, 0.5)
    base = world.draw(seed, objects=[subject, *others], distractors=0)
    xy = _scatter(rng, [subject, *unknown, *others], {}, world)
    spec = _spec(base, rng, xy)
    c = xy[subject]
    world.apply(spec)
    q = None
    for _ in range(20):
        q = _look_at(world, float(c[0]), float(c[1]), rng.uniform(0.22, 0.40), rng.uniform(-3, 3))
        if q is not None:
            break
    if q is None:
        q = world.observation_pose()
    return HardView("discs", subject, DetectionView(spec, q))


def _occluded(world: World, renderer: FrameRenderer, rng, seed: int, subject: str) -> HardView:
    """The subject touching a taller occluder that stands between it and the camera.

    The camera is 6-12 cm beyond the occluder, so the occluder's top leans over the subject
    in the image. Of 12 such poses the one hiding most of the subject is kept among those
    where the frame cuts the subject by at most 25 % (the least cut if none is).
    """
    occluder = "parallelepiped" if subject == "cylinder" else "cylinder"
    rest = [c for c in _others(rng, subject, 0.5) if c != occluder]
    base = world.draw(seed, objects=[subject, occluder, *rest], distractors=0)
    pair, u = _pair(rng, occluder, subject, world, (0.002, 0.008))
    xy = _scatter(rng, rest, pair, world)
    spec = _spec(base, rng, xy)
    world.apply(spec)
    best, best_key = world.observation_pose(), (math.inf, 0.0)
    for _ in range(12):
        cam = pair[occluder] - u * rng.uniform(0.06, 0.12)
        z, yaw = rng.uniform(0.28, 0.40), rng.uniform(-3, 3)
        q = _look_at(world, float(cam[0]), float(cam[1]), z, yaw)
        if q is None:
            continue
        world.teleport_arm(q)
        cut = truncations(world, renderer, [subject], renderer.height)[subject]
        hidden = occlusion(world, renderer, subject, occluder) if cut <= 0.25 else 0.0
        key = (max(cut - 0.25, 0.0), -hidden)  # in view first, then the most hidden
        if key < best_key:
            best, best_key = q, key
    return HardView("occluded", subject, DetectionView(spec, best), occluder)


def _cut(
    world: World, renderer: FrameRenderer, rng, seed: int, subject: str, case: str
) -> HardView:
    """Bisect the camera's offset from the subject until the frame cuts it by the case's range."""
    lo, hi = CUT_RANGES[case]
    k = int(rng.integers(1, 3)) if rng.random() < 0.3 else 0
    spec = world.draw(seed, objects=[subject, *_others(rng, subject)], distractors=k)
    world.apply(spec)
    c = next(np.array([p.x, p.y]) for p in spec.placements if p.name == subject)
    target = rng.uniform(lo, hi)
    best, best_err = world.observation_pose(), math.inf
    for _ in range(10):
        t, z, yaw = rng.uniform(-math.pi, math.pi), rng.uniform(0.22, 0.40), rng.uniform(-3, 3)
        u = np.array([math.cos(t), math.sin(t)])
        near, far = 0.0, 0.3
        for _ in range(9):
            d = (near + far) / 2
            q = _look_at(world, *(c + d * u), z, yaw)
            if q is None:
                far = d
                continue
            world.teleport_arm(q)
            tr = truncations(world, renderer, [subject], renderer.height)[subject]
            if abs(tr - target) < best_err:
                best, best_err = q, abs(tr - target)
            if lo <= tr <= hi and abs(tr - target) < 0.05:
                return HardView(case, subject, DetectionView(spec, q))
            near, far = (d, far) if tr < target else (near, d)
    return HardView(case, subject, DetectionView(spec, best))


def draw_hard_view(world: World, renderer: FrameRenderer, seed: int, case: str) -> HardView:
    """The hard-case image ``case`` of scene seed ``seed`` (see the module docstring)."""
    if case not in HARD_CASES:
        raise ValueError(f"unknown hard case {case!r}; expected one of {HARD_CASES}")
    rng = np.random.default_rng([int(seed), 15])
    subject = str(rng.choice(OBJECT_CLASSES))
    if case in CUT_RANGES:
        return _cut(world, renderer, rng, seed, subject, case)
    if case == "occluded":
        return _occluded(world, renderer, rng, seed, subject)
    if case == "arm_shadow":
        return _arm_shadow(world, renderer, rng, seed, subject)
    make = {
        "low_contrast": _low_contrast,
        "deep_shadow": _deep_shadow,
        "discs": _discs,
    }[case]
    return make(world, rng, seed, subject)


def _pixels(world: World, renderer: FrameRenderer, name: str) -> int:
    g = renderer.snapshot(world, segmentation=True)
    m = object_masks(world, renderer.render_segmentation(g)).get(name)
    return int(m.sum()) if m is not None else 0


def occlusion(world: World, renderer: FrameRenderer, subject: str, occluder: str) -> float:
    """Fraction of ``subject``'s pixels that ``occluder`` hides in the current view.

    Renders the segmentation again with the occluder lifted away (no physics step), then
    puts it back: 1 - visible / visible-without-occluder.
    """
    seen = _pixels(world, renderer, subject)
    with world.lifted_away(occluder):
        alone = _pixels(world, renderer, subject)
    return round(1.0 - seen / alone, 4) if alone else 0.0
