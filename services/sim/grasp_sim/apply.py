"""Applying a SceneSpec to a compiled model: model parameters, object poses, the robot at rest.

Objects in the spec are dropped at their pose with contacts on; the others are parked off the
table with contacts off and gravity compensated, so they stay put for free. The arm starts at
the observation pose with the gripper open, and the objects settle into their contacts.
"""

from __future__ import annotations

import mujoco
import numpy as np

from grasp_sim.catalogue import (
    ALL_OBJECTS,
    LIGHTS,
    OBJECT_SPECS,
    TABLE_MATERIALS,
    park_position,
    quat_z,
)
from grasp_sim.model import ModelIds
from grasp_sim.scene import SceneSpec

SETTLE_STEPS = 100  # physics steps after placing, so objects rest in their contacts


def apply_appearance(m: mujoco.MjModel, ids: ModelIds, spec: SceneSpec) -> None:
    """Table material and tint, and the lights, of ``spec``."""
    mat = int(ids.table_mats[TABLE_MATERIALS.index(spec.table_material)])
    m.geom_matid[ids.table] = mat
    m.mat_rgba[ids.table_mats] = [1.0, 1.0, 1.0, 1.0]
    m.mat_rgba[mat] = list(spec.table_rgba)
    for light in spec.lights:
        lid = ids.lights[LIGHTS.index(light.name)]
        m.light_dir[lid] = light.dir
        m.light_pos[lid] = light.pos
        m.light_diffuse[lid] = light.diffuse
        m.light_ambient[lid] = light.ambient
        m.light_specular[lid] = light.specular


def apply_objects(m: mujoco.MjModel, d: mujoco.MjData, ids: ModelIds, spec: SceneSpec) -> None:
    """Every object body: placed with its colour if in ``spec``, else parked and inert."""
    placed = {p.name: p for p in spec.placements}
    for i, name in enumerate(ALL_OBJECTS):
        obj = OBJECT_SPECS[name]
        adr, body = ids.obj_qpos[name], ids.obj_body[name]
        geoms = ids.obj_geoms[name]
        p = placed.get(name)
        if p is not None:
            d.qpos[adr : adr + 3] = [p.x, p.y, obj.rest_z]
            d.qpos[adr + 3 : adr + 7] = quat_z(p.yaw)
            m.geom_rgba[geoms] = p.rgba
            m.geom_contype[geoms] = 1
            m.geom_conaffinity[geoms] = 3
            m.body_gravcomp[body] = 0.0
        else:  # parked: no contacts, gravity compensated, so it stays put for free
            d.qpos[adr : adr + 3] = park_position(i, obj)
            d.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
            m.geom_rgba[geoms] = [0.5, 0.5, 0.5, 1.0]
            m.geom_contype[geoms] = 0
            m.geom_conaffinity[geoms] = 0
            m.body_gravcomp[body] = 1.0


def apply_scene(
    m: mujoco.MjModel, d: mujoco.MjData, ids: ModelIds, spec: SceneSpec, arm_q: np.ndarray
) -> None:
    """Reset ``d`` to ``spec``: arm at ``arm_q`` at rest, gripper open, objects settled."""
    apply_appearance(m, ids, spec)
    mujoco.mj_resetData(m, d)
    apply_objects(m, d, ids, spec)
    d.qpos[ids.arm_qpos] = arm_q
    d.ctrl[ids.arm_act] = arm_q
    d.qpos[ids.finger_qpos] = ids.finger_range[:, 1]
    d.ctrl[ids.finger_act] = ids.finger_range[:, 1]
    mujoco.mj_forward(m, d)
    mujoco.mj_step(m, d, nstep=SETTLE_STEPS)  # let objects settle into their contacts
    d.time = 0.0
