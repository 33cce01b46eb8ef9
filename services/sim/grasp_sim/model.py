"""MuJoCo spec assembly and the index bookkeeping of a compiled model.

One model per gripper ('two', 'three'): scene.xml + robot.xml + gripper_<gripper>.xml + every
object body of the catalogue, parked. A scene never recompiles it; it only moves bodies and
edits model parameters (grasp_sim.apply).
"""

from __future__ import annotations

import mujoco
import numpy as np

from grasp_sim.catalogue import (
    ALL_OBJECTS,
    ARM_JOINTS,
    ASSETS,
    CAMERA,
    GRIPPERS,
    LIGHTS,
    OBJECT_SPECS,
    TABLE_MATERIALS,
    park_position,
)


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
        body.pos = park_position(i, spec)
        body.add_freejoint().name = f"{name}_free"
        spec.build(body, spec.mass)
    return scene


def compile_model(gripper: str, timestep: float) -> mujoco.MjModel:
    """The compiled model of ``gripper`` with the physics ``timestep``."""
    m = build_spec(gripper).compile()
    m.opt.timestep = timestep
    return m


class ModelIds:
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
        self.table_mats = np.array([model.material(n).id for n in TABLE_MATERIALS])
        self.lights = np.array([model.light(n).id for n in LIGHTS])
        self.obj_body = {n: model.body(n).id for n in ALL_OBJECTS}
        self.obj_qpos = {n: model.jnt_qposadr[model.joint(f"{n}_free").id] for n in ALL_OBJECTS}
        self.obj_dof = {n: model.jnt_dofadr[model.joint(f"{n}_free").id] for n in ALL_OBJECTS}
        self.geom_obj = np.full(model.ngeom, -1, dtype=int)
        self.obj_geoms: dict[str, np.ndarray] = {}
        for k, n in enumerate(ALL_OBJECTS):
            gs = np.flatnonzero(model.geom_bodyid == self.obj_body[n])
            self.geom_obj[gs] = k
            self.obj_geoms[n] = gs
