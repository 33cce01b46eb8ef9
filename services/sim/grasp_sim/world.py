"""The zgrasp MuJoCo world: table, RRP SCARA arm, two gripper variants, objects and lights.

One compiled model per gripper ('two', 'three'); both hold every object body (the three
classes and a pool of distractors), so a scene only moves bodies and edits model parameters
(colours, table material, lights) instead of recompiling. Objects not in the scene are parked
on the table far outside every camera view with collisions and gravity switched off.
Everything random in a scene comes from ``np.random.default_rng(seed)``.

Geom groups: 0 table, 1 objects (visual and collision in one geom), 2 robot visuals,
3 robot collision geoms (hidden by default viewers), 5 sites.
"""

from __future__ import annotations

import colorsys
import copy
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from grasp_bus.kinematics import Scara, wrap_angle

log = logging.getLogger(__name__)

GRIPPERS = ("two", "three")
OBJECT_CLASSES = ("cylinder", "parallelepiped", "toroid")
ARM_JOINTS = ("shoulder", "elbow", "lift", "wrist")
CAMERA = "gripper_cam"

ASSETS = Path(__file__).resolve().parent / "assets"
IMAGE_SIZE = (224, 224)  # width, height of gripper_cam frames
TABLE_TOP_Z = 0.0
WORKSPACE = (0.22, 0.50, -0.16, 0.16)  # xmin, xmax, ymin, ymax of object centres
FINGER_CLEARANCE = 0.072  # object centre to any neighbour's edge: room for open fingers
OBJECT_GAP = 0.03  # extra gap between bounding circles of neighbours
PARK_X = -0.70  # parked objects line up along y at this x (camera never looks there)

# Joint motion limits the planner must respect (the servos do not enforce them).
_MOTION_LIMITS = {
    "shoulder": (1.5, 4.0, 20.0),
    "elbow": (2.0, 5.0, 25.0),
    "lift": (0.3, 1.5, 10.0),
    "wrist": (3.0, 8.0, 40.0),
}
_OBJ_FRICTION = (0.8, 0.005, 0.0001)


OBSERVATION_Z = 0.39  # TCP height of the look: sees the whole workspace, and lies inside the
# camera heights the detection dataset is rendered from (grasp_sim.dataset: 0.22-0.40 m)


@dataclass
class ObjectState:
    """Ground-truth state of one scene object.

    size (metres): cylinder (radius, height); parallelepiped (lx, ly, lz) full edge lengths,
    lx along the body x axis; toroid (major radius, minor radius); distractor full extents
    (dx, dy, dz) of its body-frame bounding box.
    """

    name: str
    kind: str  # class name or "distractor"
    pos: np.ndarray  # (3,) world
    quat: np.ndarray  # (4,) wxyz
    yaw: float  # rad, about world z, of the body x axis
    size: tuple[float, ...]


@dataclass
class SceneInfo:
    """What reset() put on the table."""

    seed: int
    gripper: str
    objects: list[str]  # class objects present
    distractors: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _ObjSpec:
    name: str
    kind: str
    size: tuple[float, ...]
    radius: float  # bounding circle in the table plane
    rest_z: float  # body origin height when resting on the table
    mass: float
    build: Callable[[mujoco.MjsBody, float], None]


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


def _quat_z(a: float) -> list[float]:
    return [math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]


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
        friction=(0.8, 0.005, 0.002),
    )


def _build_ellipsoid(b, m):
    _geom(
        b,
        "distractor1",
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        (0.032, 0.022, 0.016),
        m,
        condim=6,
        friction=(0.8, 0.005, 0.002),
    )


def _build_capsule(b, m):
    g = _geom(
        b,
        "distractor2",
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        (0.014, 0.03),
        m,
        condim=6,
        friction=(0.8, 0.005, 0.002),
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
        g.quat = _quat_z(i * math.pi / 3)


OBJECT_SPECS: dict[str, _ObjSpec] = {
    s.name: s
    for s in (
        _ObjSpec("cylinder", "cylinder", (0.022, 0.06), 0.022, 0.03, 0.08, _build_cylinder),
        _ObjSpec(
            "parallelepiped",
            "parallelepiped",
            (0.07, 0.036, 0.05),
            math.hypot(0.035, 0.018),
            0.025,
            0.09,
            _build_box,
        ),
        _ObjSpec("toroid", "toroid", (0.026, 0.009), 0.035, 0.009, 0.06, _build_toroid),
        _ObjSpec("distractor0", "distractor", (0.04, 0.04, 0.04), 0.02, 0.02, 0.05, _build_sphere),
        _ObjSpec(
            "distractor1", "distractor", (0.064, 0.044, 0.032), 0.032, 0.016, 0.05, _build_ellipsoid
        ),
        _ObjSpec(
            "distractor2", "distractor", (0.088, 0.028, 0.028), 0.044, 0.014, 0.05, _build_capsule
        ),
        _ObjSpec(
            "distractor3",
            "distractor",
            (0.06, 0.06, 0.024),
            math.hypot(0.03, 0.008),
            0.012,
            0.06,
            _build_cross,
        ),
        _ObjSpec(
            "distractor4",
            "distractor",
            (0.05, 0.025 * math.sqrt(3), 0.04),
            0.025,
            0.02,
            0.07,
            _build_hex,
        ),
    )
}
DISTRACTORS = tuple(n for n, s in OBJECT_SPECS.items() if s.kind == "distractor")
ALL_OBJECTS = OBJECT_CLASSES + DISTRACTORS


def _strip_prefix(name: str) -> str:
    for p in ("robot/gripper/", "robot/"):
        if name.startswith(p):
            return name[len(p) :]
    return name


def build_spec(gripper: str) -> mujoco.MjSpec:
    """Scene spec: scene.xml + robot.xml + gripper_<gripper>.xml + every object body."""
    if gripper not in GRIPPERS:
        raise ValueError(f"unknown gripper {gripper!r}; expected one of {GRIPPERS}")
    scene = mujoco.MjSpec.from_file(str(ASSETS / "scene.xml"))
    robot = mujoco.MjSpec.from_file(str(ASSETS / "robot.xml"))
    grip = mujoco.MjSpec.from_file(str(ASSETS / f"gripper_{gripper}.xml"))
    robot.attach(grip, prefix="gripper/", site=robot.site("gripper_mount"))
    scene.attach(robot, prefix="robot/", frame=scene.worldbody.add_frame())
    # Public names (joints, bodies, camera...) without the attach prefixes; materials and
    # default classes keep theirs (they are referenced by name inside the spec).
    for kind in ("bodies", "joints", "geoms", "sites", "cameras", "actuators"):
        for el in getattr(scene, kind):
            el.name = _strip_prefix(el.name)
    for act in scene.actuators:
        act.target = _strip_prefix(act.target)
    for i, name in enumerate(ALL_OBJECTS):
        spec = OBJECT_SPECS[name]
        body = scene.worldbody.add_body()
        body.name = name
        body.pos = [PARK_X, -0.5 + 0.125 * i, spec.rest_z]
        body.add_freejoint().name = f"{name}_free"
        spec.build(body, spec.mass)
    return scene


class _Ids:
    """Index bookkeeping of one compiled model."""

    def __init__(self, model: mujoco.MjModel, gripper: str) -> None:
        jid = [model.joint(n).id for n in ARM_JOINTS]
        self.arm_qpos = np.array([model.jnt_qposadr[j] for j in jid])
        self.arm_dof = np.array([model.jnt_dofadr[j] for j in jid])
        self.arm_act = np.array([model.actuator(n).id for n in ARM_JOINTS])
        fingers = (
            ["finger_left", "finger_right"]
            if gripper == "two"
            else [f"finger{i}" for i in range(3)]
        )
        self.fingers = fingers
        fj = [model.joint(n).id for n in fingers]
        self.finger_qpos = np.array([model.jnt_qposadr[j] for j in fj])
        self.finger_dof = np.array([model.jnt_dofadr[j] for j in fj])
        self.finger_act = np.array([model.actuator(n).id for n in fingers])
        self.finger_range = model.jnt_range[fj].copy()
        pads = ["pad_left", "pad_right"] if gripper == "two" else [f"pad{i}" for i in range(3)]
        self.pad_geoms = np.array([model.geom(n).id for n in pads])
        self.pad_finger = {int(g): i for i, g in enumerate(self.pad_geoms)}
        self.tcp = model.site("tcp").id
        self.cam = model.camera(CAMERA).id
        self.table = model.geom("table").id
        self.table_mats = np.array(
            [
                model.material(n).id
                for n in ("table_flat", "table_gradient", "table_checker", "table_noise")
            ]
        )
        self.lights = np.array([model.light(n).id for n in ("key", "fill")])
        self.obj_body = {n: model.body(n).id for n in ALL_OBJECTS}
        self.obj_qpos = {n: model.jnt_qposadr[model.joint(f"{n}_free").id] for n in ALL_OBJECTS}
        self.obj_dof = {n: model.jnt_dofadr[model.joint(f"{n}_free").id] for n in ALL_OBJECTS}
        self.geom_obj = np.full(model.ngeom, -1, dtype=int)
        self.obj_geoms: dict[str, np.ndarray] = {}
        for k, n in enumerate(ALL_OBJECTS):
            gs = np.flatnonzero(model.geom_bodyid == self.obj_body[n])
            self.geom_obj[gs] = k
            self.obj_geoms[n] = gs


class World:
    """Seeded MuJoCo scenes of the SCARA + gripper; both gripper models compiled once."""

    def __init__(self, control_dt: float = 0.01, timestep: float = 0.002) -> None:
        n_sub = round(control_dt / timestep)
        if n_sub < 1 or abs(n_sub * timestep - control_dt) > 1e-9:
            raise ValueError(f"control_dt {control_dt} must be a multiple of timestep {timestep}")
        self.control_dt = float(control_dt)
        self.timestep = float(timestep)
        self._substeps = int(n_sub)
        self.models: dict[str, mujoco.MjModel] = {}
        self._datas: dict[str, mujoco.MjData] = {}
        self._ids: dict[str, _Ids] = {}
        self._desc: dict[str, dict] = {}
        self._pad_base: dict[str, float] = {}  # pad face distance from the tool axis at q = 0
        for g in GRIPPERS:
            m = build_spec(g).compile()
            m.opt.timestep = self.timestep
            self.models[g] = m
            self._datas[g] = mujoco.MjData(m)
            self._ids[g] = _Ids(m, g)
            self._desc[g] = self._analyse(g)
        self._scara = Scara.from_description(self._desc["two"])
        self._q_obs = self._compute_observation_pose()
        for g in GRIPPERS:
            self._desc[g]["observation_pose"] = self._q_obs.tolist()
        self.gripper: str = "two"
        self.model: mujoco.MjModel = self.models["two"]
        self.data: mujoco.MjData = self._datas["two"]
        self._in_scene: list[str] = []
        self.reset(0, "two")

    # ------------------------------------------------------------------ model facts
    def _analyse(self, g: str) -> dict:
        """Measure geometry from the compiled model so description() never drifts from it."""
        m, ids = self.models[g], self._ids[g]
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        anchors = {n: d.joint(n).xanchor.copy() for n in ARM_JOINTS}
        tcp = d.site_xpos[ids.tcp].copy()
        tool = d.site_xmat[ids.tcp].reshape(3, 3).copy()
        yaw_offset = math.atan2(tool[1, 0], tool[0, 0])  # all arm joints are 0 here
        l1 = float(np.linalg.norm(anchors["elbow"][:2] - anchors["shoulder"][:2]))
        l2 = float(np.linalg.norm(tcp[:2] - anchors["elbow"][:2]))
        lift_axis = d.joint("lift").xaxis
        lift_sign = float(np.sign(lift_axis[2]))
        cam_off = tool.T @ (d.cam_xpos[ids.cam] - tcp)
        pad_z = []
        pad_r = []
        for gid in ids.pad_geoms:
            size = m.geom_size[gid]
            pad_z.append(d.geom_xpos[gid][2] - size[2])
            pad_r.append(np.linalg.norm(d.geom_xpos[gid][:2] - tcp[:2]) - size[0])
        pad_height = float(2 * m.geom_size[ids.pad_geoms[0]][2])
        palm_z = d.xpos[m.body(ids.fingers[0]).id][2]  # finger bodies start at the palm bottom
        tip_z = float(min(pad_z))
        base = float(np.mean(pad_r))  # pad face distance from the axis at q = 0
        self._pad_base[g] = base
        qmax = ids.finger_range[:, 1]
        max_open = self._opening_from_q(g, qmax)
        min_open = self._opening_from_q(g, ids.finger_range[:, 0])
        joints = []
        for n in ARM_JOINTS:
            j = m.joint(n)
            vmax, amax, jmax = _MOTION_LIMITS[n]
            joints.append(
                {
                    "name": n,
                    "type": "slide" if j.type[0] == mujoco.mjtJoint.mjJNT_SLIDE else "hinge",
                    "unit": "m" if j.type[0] == mujoco.mjtJoint.mjJNT_SLIDE else "rad",
                    "lower": float(j.range[0]),
                    "upper": float(j.range[1]),
                    "max_velocity": vmax,
                    "max_acceleration": amax,
                    "max_jerk": jmax,
                }
            )
        fovy = float(m.cam_fovy[ids.cam])
        finger_angles = []
        for fname in ids.fingers:
            ax = d.joint(fname).xaxis  # opening direction in world = tool frame here
            finger_angles.append(math.degrees(math.atan2(ax[1], ax[0])))
        gripper_desc = {
            "name": g,
            "fingers": len(ids.fingers),
            "finger_joints": list(ids.fingers),
            "finger_angles_deg": finger_angles,
            "closing": "along tool x" if g == "two" else "radial, 120 deg apart",
            "finger_length": float(palm_z - tip_z),
            "pad_height": pad_height,
            "tcp_to_fingertip": float(tcp[2] - tip_z),
            "max_opening": max_open,
            "min_opening": min_open,
            "opening_definition": "gap between pads" if g == "two" else "2 x mean pad radius",
            "max_squeeze_force": float(m.actuator_forcerange[ids.finger_act[0]][1]),
        }
        return {
            "schema": "zgrasp.world/1",
            "robot": "RRP SCARA with wrist roll",
            "joint_names": list(ARM_JOINTS),
            "joints": joints,
            "l1": l1,
            "l2": l2,
            "base_xy": [float(anchors["shoulder"][0]), float(anchors["shoulder"][1])],
            "shoulder_z": float(anchors["shoulder"][2]),
            "tcp_z0": float(tcp[2]),
            "lift_sign": lift_sign,
            "tcp_z_relation": "tcp_z = tcp_z0 + lift_sign * lift",
            "yaw_offset": float(yaw_offset),
            "yaw_relation": "tool_yaw = shoulder + elbow + wrist + yaw_offset",
            "elbow_convention": "right: elbow >= 0, left: elbow <= 0",
            "tool_frame": "x = finger closing axis ('two'), z up; TCP between pad centres",
            "camera": {
                "name": CAMERA,
                "offset_tool": [float(v) for v in cam_off],
                "fovy_deg": fovy,
                "image_size": list(IMAGE_SIZE),
                "axes": "camera x = tool x, camera y = tool y, looks along -z (down)",
                "pixels": "u = cx + fx*X/-Z right, v = cy - fy*Y/-Z down, cx = w/2, cy = h/2",
            },
            "camera_offset_tool": [float(v) for v in cam_off],
            "camera_fovy_deg": fovy,
            "image_size": list(IMAGE_SIZE),
            "control_dt": self.control_dt,
            "timestep": self.timestep,
            "table_top_z": TABLE_TOP_Z,
            "workspace": list(WORKSPACE),
            "gripper": g,
            **{k: v for k, v in gripper_desc.items() if k not in ("name",)},
            "objects": {
                n: {
                    "kind": OBJECT_SPECS[n].kind,
                    "size": list(OBJECT_SPECS[n].size),
                    "rest_z": OBJECT_SPECS[n].rest_z,
                    "mass": OBJECT_SPECS[n].mass,
                    "bounding_radius": OBJECT_SPECS[n].radius,
                }
                for n in OBJECT_CLASSES
            },
            "object_size_convention": {
                "cylinder": "radius, height",
                "parallelepiped": "lx, ly, lz (full edges, lx along body x)",
                "toroid": "major radius, minor radius (lies flat)",
                "distractor": "bounding box full extents dx, dy, dz",
            },
            "distractors": list(DISTRACTORS),
            "object_classes": list(OBJECT_CLASSES),
            "grippers_available": list(GRIPPERS),
            "gripper_params": gripper_desc,
        }

    def _opening_from_q(self, g: str, q: np.ndarray) -> float:
        base = self._pad_base[g]
        q = np.asarray(q, dtype=float)
        if g == "two":
            return float(2 * base + q[0] + q[1])
        return float(2 * (base + np.mean(q)))

    def _compute_observation_pose(self) -> np.ndarray:
        desc = self._desc["two"]
        xmin, xmax, ymin, ymax = WORKSPACE
        centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
        off = np.array(desc["camera_offset_tool"][:2])  # tool yaw 0: tool frame = world
        x, y = centre - off
        return self._scara.ik(float(x), float(y), OBSERVATION_Z, 0.0, elbow="right")

    # ------------------------------------------------------------------ scene
    def reset(
        self,
        seed: int,
        gripper: str | None = None,
        objects: Sequence[str] | None = None,
        distractors: int | None = None,
        poses: dict[str, Sequence[float]] | None = None,
    ) -> SceneInfo:
        """New seeded scene; all randomness from default_rng(seed), identical for identical args.

        The gripper is drawn from the seed even when given, so one seed is one object layout
        whichever gripper is mounted. ``poses`` places named objects at (x, y, yaw) instead of
        their drawn pose (tests use it, e.g. to put an object out of reach).
        """
        if gripper is not None and gripper not in GRIPPERS:
            raise ValueError(f"unknown gripper {gripper!r}; expected one of {GRIPPERS}")
        if isinstance(objects, str):
            objects = [objects]
        wanted = list(OBJECT_CLASSES) if objects is None else list(objects)
        for o in wanted:
            if o not in OBJECT_CLASSES:
                raise ValueError(f"unknown object {o!r}; expected names from {OBJECT_CLASSES}")
        present = [o for o in OBJECT_CLASSES if o in wanted]
        k = 0 if distractors is None else int(distractors)
        if not 0 <= k <= len(DISTRACTORS):
            raise ValueError(f"distractors must be in [0, {len(DISTRACTORS)}], got {distractors}")
        seed = int(seed)
        rng = np.random.default_rng(seed)
        drawn_gripper = GRIPPERS[int(rng.integers(len(GRIPPERS)))]
        gripper = drawn_gripper if gripper is None else gripper
        picked = sorted(int(i) for i in rng.choice(len(DISTRACTORS), size=k, replace=False))
        extra = [DISTRACTORS[i] for i in picked]
        scene = present + extra
        xy = self._place(rng, scene)
        yaws = rng.uniform(-math.pi, math.pi, size=len(scene))
        colours = [self._random_colour(rng) for _ in scene]
        for name, pose in (poses or {}).items():
            if name not in scene:
                raise ValueError(f"pose given for {name!r}, which is not in the scene {scene}")
            if len(pose) != 3 or not np.all(np.isfinite(pose)):
                raise ValueError(f"pose of {name!r} must be finite (x, y, yaw), got {list(pose)}")
            j = scene.index(name)
            xy[j] = np.array(pose[:2], dtype=float)
            yaws[j] = float(pose[2])

        self.gripper = gripper
        self.model = m = self.models[gripper]
        self.data = d = self._datas[gripper]
        ids = self._ids[gripper]
        self._in_scene = scene
        self._randomise_appearance(rng, m, ids)

        mujoco.mj_resetData(m, d)
        for i, name in enumerate(ALL_OBJECTS):
            spec = OBJECT_SPECS[name]
            adr, body = ids.obj_qpos[name], ids.obj_body[name]
            geoms = ids.obj_geoms[name]
            if name in scene:
                j = scene.index(name)
                d.qpos[adr : adr + 3] = [xy[j][0], xy[j][1], spec.rest_z]
                d.qpos[adr + 3 : adr + 7] = _quat_z(yaws[j])
                m.geom_rgba[geoms] = colours[j]
                m.geom_contype[geoms] = 1
                m.geom_conaffinity[geoms] = 3
                m.body_gravcomp[body] = 0.0
            else:  # parked: no contacts, gravity compensated, so it stays put for free
                d.qpos[adr : adr + 3] = [PARK_X, -0.5 + 0.125 * i, spec.rest_z]
                d.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
                m.geom_rgba[geoms] = [0.5, 0.5, 0.5, 1.0]
                m.geom_contype[geoms] = 0
                m.geom_conaffinity[geoms] = 0
                m.body_gravcomp[body] = 1.0
        d.qpos[ids.arm_qpos] = self._q_obs
        d.ctrl[ids.arm_act] = self._q_obs
        d.qpos[ids.finger_qpos] = ids.finger_range[:, 1]
        d.ctrl[ids.finger_act] = ids.finger_range[:, 1]
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=100)  # let objects settle into their contacts
        d.time = 0.0
        info = SceneInfo(seed=seed, gripper=gripper, objects=present, distractors=extra)
        log.debug("reset %s", info)
        return info

    def _place(self, rng: np.random.Generator, names: list[str]) -> list[np.ndarray]:
        xmin, xmax, ymin, ymax = WORKSPACE
        for _ in range(100):
            placed: list[np.ndarray] = []
            for n in names:
                r = OBJECT_SPECS[n].radius
                for _ in range(500):
                    p = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
                    ok = all(
                        np.linalg.norm(p - q) >= _min_distance(r, OBJECT_SPECS[o].radius)
                        for q, o in zip(placed, names, strict=False)
                    )
                    if ok and self._scara.reachable(p[0], p[1], 0.2, 0.0):
                        placed.append(p)
                        break
                else:
                    break
            if len(placed) == len(names):
                return placed
        raise RuntimeError(f"could not place {names} in workspace {WORKSPACE}")

    @staticmethod
    def _random_colour(rng: np.random.Generator) -> np.ndarray:
        h = rng.uniform(0.0, 1.0)
        s = rng.uniform(0.55, 0.95)
        v = rng.uniform(0.45, 0.95)
        return np.array([*colorsys.hsv_to_rgb(h, s, v), 1.0])

    @staticmethod
    def _randomise_appearance(rng: np.random.Generator, m: mujoco.MjModel, ids: _Ids) -> None:
        mat = int(ids.table_mats[int(rng.integers(len(ids.table_mats)))])
        m.geom_matid[ids.table] = mat
        grey = rng.uniform(0.55, 0.9)
        tint = np.clip(grey * (1.0 + rng.uniform(-0.08, 0.08, size=3)), 0.0, 1.0)
        m.mat_rgba[ids.table_mats] = [1.0, 1.0, 1.0, 1.0]
        m.mat_rgba[mat] = [*tint, 1.0]
        xmin, xmax, ymin, ymax = WORKSPACE
        target = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])
        for k, lid in enumerate(ids.lights):
            if k == 0:
                # Key light (casts shadows) from the far side of the table, opposite the base,
                # so the arm's shadow falls towards the base, mostly outside the workspace.
                az = rng.uniform(-math.radians(45), math.radians(45))
                el = rng.uniform(math.radians(45), math.radians(70))
            else:  # fill light (no shadows) from anywhere
                az = rng.uniform(-math.pi, math.pi)
                el = rng.uniform(math.radians(40), math.radians(85))
            direction = -np.array(
                [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
            )
            m.light_dir[lid] = direction
            m.light_pos[lid] = target - 2.0 * direction
            if k == 0:
                m.light_diffuse[lid] = rng.uniform(0.4, 0.7) * (1 + rng.uniform(-0.1, 0.1, 3))
                m.light_ambient[lid] = rng.uniform(0.15, 0.3) * np.ones(3)
                m.light_specular[lid] = rng.uniform(0.05, 0.3) * np.ones(3)
            else:
                m.light_diffuse[lid] = rng.uniform(0.1, 0.3) * np.ones(3)
                m.light_ambient[lid] = rng.uniform(0.0, 0.1) * np.ones(3)
                m.light_specular[lid] = 0.0

    # ------------------------------------------------------------------ geometry queries
    def observation_pose(self) -> np.ndarray:
        """Arm q from which gripper_cam sees the whole workspace from above (tool yaw 0)."""
        return self._q_obs.copy()

    def workspace(self) -> tuple[float, float, float, float]:
        """xmin, xmax, ymin, ymax of object centres (all reachable, all in the overview image)."""
        return WORKSPACE

    def description(self) -> dict:
        """Everything a planner needs (kinematics, limits, camera, gripper, objects), JSON-able."""
        desc = copy.deepcopy(self._desc[self.gripper])
        desc["grippers"] = {g: copy.deepcopy(self._desc[g]["gripper_params"]) for g in GRIPPERS}
        return desc

    # ------------------------------------------------------------------ arm
    def arm_q(self) -> np.ndarray:
        """Measured arm joint positions (shoulder, elbow, lift, wrist)."""
        return self.data.qpos[self._ids[self.gripper].arm_qpos].copy()

    def arm_qd(self) -> np.ndarray:
        """Measured arm joint velocities."""
        return self.data.qvel[self._ids[self.gripper].arm_dof].copy()

    def arm_target(self) -> np.ndarray:
        """Current servo setpoints of the arm (where the trajectory generator left them)."""
        return self.data.ctrl[self._ids[self.gripper].arm_act].copy()

    def set_arm_target(self, q: np.ndarray) -> None:
        """Position-servo setpoints for the 4 arm joints (clipped to the ctrl ranges)."""
        act = self._ids[self.gripper].arm_act
        rng = self.model.actuator_ctrlrange[act]
        self.data.ctrl[act] = np.clip(np.asarray(q, dtype=float)[:4], rng[:, 0], rng[:, 1])

    def step(self, n_control: int = 1) -> None:
        """Advance n control periods (control_dt each) of physics."""
        if n_control > 0:
            mujoco.mj_step(self.model, self.data, nstep=self._substeps * int(n_control))

    def teleport_arm(self, q: np.ndarray) -> None:
        """Put the arm at q at rest (qpos and setpoints) and recompute kinematics; for datasets."""
        ids = self._ids[self.gripper]
        q = np.asarray(q, dtype=float)[:4]
        self.data.qpos[ids.arm_qpos] = q
        self.data.qvel[ids.arm_dof] = 0.0
        self.set_arm_target(q)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ gripper
    def set_gripper(self, command: str) -> None:
        """Set the finger setpoints: "open" = fully open, "close" = squeeze past the object."""
        ids = self._ids[self.gripper]
        if command == "open":
            self.data.ctrl[ids.finger_act] = ids.finger_range[:, 1]
        elif command == "close":
            self.data.ctrl[ids.finger_act] = self.model.actuator_ctrlrange[ids.finger_act, 0]
        else:
            raise ValueError(f"gripper command must be 'open' or 'close', got {command!r}")

    def hold_gripper(self) -> None:
        """Set the finger setpoints to where the fingers are now (a stopped gripper motion)."""
        ids = self._ids[self.gripper]
        rng = self.model.actuator_ctrlrange[ids.finger_act]
        q = self.data.qpos[ids.finger_qpos]
        self.data.ctrl[ids.finger_act] = np.clip(q, rng[:, 0], rng[:, 1])

    def gripper_opening(self) -> float:
        """Metres between the pads ('two') or twice the mean pad radius ('three')."""
        q = self.data.qpos[self._ids[self.gripper].finger_qpos]
        return self._opening_from_q(self.gripper, q)

    def actuate_gripper(self, command: str, max_time: float = 1.5) -> tuple[float, str | None]:
        """Command the fingers and step until they stop moving; returns (opening, held object)."""
        self.set_gripper(command)
        ids = self._ids[self.gripper]
        still, min_steps = 0, max(1, round(0.08 / self.control_dt))
        for i in range(max(1, round(max_time / self.control_dt))):
            self.step(1)
            v = np.abs(self.data.qvel[ids.finger_dof]).max()
            still = still + 1 if v < 2e-3 else 0
            if i >= min_steps and still >= 5:
                break
        return self.gripper_opening(), self.held_object()

    def held_object(self) -> str | None:
        """Scene object touched by the pads of at least 2 fingers (most fingers wins)."""
        ids = self._ids[self.gripper]
        d = self.data
        touched: dict[int, set[int]] = {}
        for c in d.contact[: d.ncon]:
            for pad, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                f = ids.pad_finger.get(int(pad))
                if f is not None:
                    k = int(ids.geom_obj[other])
                    if k >= 0:
                        touched.setdefault(k, set()).add(f)
        best, best_n = None, 1
        for k, fingers in sorted(touched.items()):
            if ALL_OBJECTS[k] in self._in_scene and len(fingers) > best_n:
                best, best_n = ALL_OBJECTS[k], len(fingers)
        return best

    # ------------------------------------------------------------------ state queries
    def object_states(self) -> list[ObjectState]:
        """Ground-truth poses of the scene objects (classes first, then distractors)."""
        ids = self._ids[self.gripper]
        out = []
        for name in self._in_scene:
            b = ids.obj_body[name]
            xmat = self.data.xmat[b].reshape(3, 3)
            spec = OBJECT_SPECS[name]
            out.append(
                ObjectState(
                    name=name,
                    kind=spec.kind,
                    pos=self.data.xpos[b].copy(),
                    quat=self.data.xquat[b].copy(),
                    yaw=math.atan2(xmat[1, 0], xmat[0, 0]),
                    size=spec.size,
                )
            )
        return out

    def object_of_geom(self, geom_id: int) -> str | None:
        """Scene object owning geom_id (None for robot, table, parked objects), for seg boxes."""
        ids = self._ids[self.gripper]
        if not 0 <= geom_id < len(ids.geom_obj):
            return None
        k = int(ids.geom_obj[geom_id])
        if k < 0 or ALL_OBJECTS[k] not in self._in_scene:
            return None
        return ALL_OBJECTS[k]

    def tcp_pose(self) -> tuple[np.ndarray, float]:
        """TCP world position and tool yaw (rad, tool x axis about world z)."""
        ids = self._ids[self.gripper]
        xmat = self.data.site_xmat[ids.tcp].reshape(3, 3)
        return self.data.site_xpos[ids.tcp].copy(), math.atan2(xmat[1, 0], xmat[0, 0])

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """gripper_cam world position and rotation (columns = camera x, y, z; looks along -z)."""
        ids = self._ids[self.gripper]
        return self.data.cam_xpos[ids.cam].copy(), self.data.cam_xmat[ids.cam].reshape(3, 3).copy()

    def camera_intrinsics(
        self, width: int = IMAGE_SIZE[0], height: int = IMAGE_SIZE[1]
    ) -> tuple[float, float, float, float]:
        """Pinhole fx, fy, cx, cy of gripper_cam (vertical fovy, square pixels).

        For a point (X, Y, Z) in camera coordinates (Z < 0 in front): u = cx + fx * X / -Z
        (rightwards), v = cy - fy * Y / -Z (downwards); pixel (i, j) has its centre at j + 0.5.
        """
        fovy = math.radians(float(self.model.cam_fovy[self._ids[self.gripper].cam]))
        fy = 0.5 * height / math.tan(0.5 * fovy)
        return fy, fy, width / 2.0, height / 2.0

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that fired since the last reset (empty = healthy)."""
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

    def kinematics(self) -> Scara:
        """Scara kinematics built from this world's description."""
        return self._scara


def _min_distance(r1: float, r2: float) -> float:
    """Centre distance keeping neighbours apart and out of the open fingers' reach."""
    return max(r1 + r2 + OBJECT_GAP, max(r1, r2) + FINGER_CLEARANCE)


__all__ = [
    "ARM_JOINTS",
    "CAMERA",
    "GRIPPERS",
    "OBJECT_CLASSES",
    "ObjectState",
    "SceneInfo",
    "World",
    "wrap_angle",
]
