"""The zgrasp MuJoCo world: table, RRP SCARA arm, two gripper variants, objects and lights.

``World`` holds one compiled model per gripper ('two', 'three') and is the sim's one handle:
seeded scenes (``reset`` = scene.draw_scene + apply.apply_scene), the robot description,
control of the arm and gripper, and ground-truth queries. What it is built from lives in its
own modules:

- ``catalogue``: names, workspace, motion limits, the object bodies and their builders;
- ``model``: MuJoCo spec assembly and the index bookkeeping of a compiled model;
- ``scene``: ``draw_scene(seed, ...) -> SceneSpec``, every random draw of a scene;
- ``apply``: putting a SceneSpec into a model (objects not in the scene are parked);
- ``description``: the robot description measured from the compiled model.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import mujoco
import numpy as np

from grasp_bus.messages import CameraModel, RobotDescription
from grasp_robotics.kinematics import Scara, wrap_angle
from grasp_sim import description as _description
from grasp_sim.apply import apply_scene
from grasp_sim.camera import camera_model, pinhole
from grasp_sim.catalogue import (
    ALL_OBJECTS,
    ARM_JOINTS,
    ASSETS,
    CAMERA,
    DISTRACTORS,
    FINGER_CLEARANCE,
    GRIPPERS,
    IMAGE_SIZE,
    MAX_DISTRACTORS,
    OBJECT_CLASSES,
    OBJECT_GAP,
    OBJECT_SPECS,
    OBSERVATION_Z,
    PARK_X,
    TABLE_TOP_Z,
    WORKSPACE,
    min_distance,
)
from grasp_sim.model import ModelIds, build_spec, compile_model
from grasp_sim.scene import SceneInfo, SceneSpec, draw_scene

log = logging.getLogger(__name__)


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
        self._ids: dict[str, ModelIds] = {}
        self._desc: dict[str, RobotDescription] = {}
        self._pad_base: dict[str, float] = {}  # pad face distance from the tool axis at q = 0
        for g in GRIPPERS:
            m = compile_model(g, self.timestep)
            self.models[g] = m
            self._datas[g] = mujoco.MjData(m)
            self._ids[g] = ModelIds(m, g)
            self._desc[g], self._pad_base[g] = _description.analyse(
                m, self._ids[g], g, self.control_dt, self.timestep
            )
        self._scara = Scara.from_description(self._desc["two"])
        self._q_obs = _description.observation_pose(self._desc["two"], self._scara)
        for g in GRIPPERS:
            self._desc[g] = _description.with_observation_pose(self._desc[g], self._q_obs)
        self.gripper: str = "two"
        self.model: mujoco.MjModel = self.models["two"]
        self.data: mujoco.MjData = self._datas["two"]
        self._in_scene: list[str] = []
        self.scene: SceneSpec | None = None  # the spec of the current scene
        self.gripper_command = "open"  # the fingers' last command: open, close or hold
        self.reset(0, "two")

    def _opening_from_q(self, g: str, q: np.ndarray) -> float:
        return _description.opening_from_q(g, self._pad_base[g], q)

    # ------------------------------------------------------------------ scene
    def draw(
        self,
        seed: int,
        gripper: str | None = None,
        objects: Sequence[str] | None = None,
        distractors: int | None = None,
        poses: dict[str, Sequence[float]] | None = None,
    ) -> SceneSpec:
        """scene.draw_scene with this world's kinematics (what reset() would set up)."""
        return draw_scene(seed, gripper, objects, distractors, poses, kinematics=self._scara)

    def apply(self, spec: SceneSpec) -> SceneInfo:
        """Set up the scene ``spec`` (with its gripper mounted); objects settle into contacts."""
        self.gripper = spec.gripper
        self.model = m = self.models[spec.gripper]
        self.data = d = self._datas[spec.gripper]
        self._in_scene = spec.names
        self.scene = spec
        self.gripper_command = "open"  # apply_scene opens the fingers
        apply_scene(m, d, self._ids[spec.gripper], spec, self._q_obs)
        info = SceneInfo(
            seed=spec.seed,
            gripper=spec.gripper,
            objects=list(spec.objects),
            distractors=list(spec.distractors),
        )
        log.debug("reset %s", info)
        return info

    def reset(
        self,
        seed: int,
        gripper: str | None = None,
        objects: Sequence[str] | None = None,
        distractors: int | None = None,
        poses: dict[str, Sequence[float]] | None = None,
    ) -> SceneInfo:
        """New seeded scene: ``apply(draw(...))``; see scene.draw_scene for the arguments.

        All randomness comes from default_rng(seed), identical for identical args. The
        gripper is drawn from the seed even when given, so one seed is one object layout
        whichever gripper is mounted. ``poses`` places named objects at (x, y, yaw) instead
        of their drawn pose (tests use it, e.g. to put an object out of reach).
        """
        return self.apply(self.draw(seed, gripper, objects, distractors, poses))

    # ------------------------------------------------------------------ geometry queries
    def observation_pose(self) -> np.ndarray:
        """Arm q from which gripper_cam sees the whole workspace from above (tool yaw 0)."""
        return self._q_obs.copy()

    def workspace(self) -> tuple[float, float, float, float]:
        """xmin, xmax, ymin, ymax of object centres (all reachable, all in the overview image)."""
        return WORKSPACE

    def description(self) -> RobotDescription:
        """Everything a planner needs (kinematics, limits, camera mount, grippers, objects)."""
        return _description.describe(self._desc, self.gripper)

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

    @contextmanager
    def lifted_away(self, name: str) -> Iterator[None]:
        """Take object ``name`` out of view for a render, then put it back (no physics step).

        For measuring occlusion (grasp_sim.hard.occlusion): the other objects stay exactly
        where they are.
        """
        adr = self._ids[self.gripper].obj_qpos[name]
        saved = self.data.qpos[adr : adr + 3].copy()
        self.data.qpos[adr : adr + 3] = [0.0, 0.0, -5.0]
        mujoco.mj_forward(self.model, self.data)
        try:
            yield
        finally:
            self.data.qpos[adr : adr + 3] = saved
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
        self.gripper_command = command

    def hold_gripper(self) -> None:
        """Set the finger setpoints to where the fingers are now (a stopped gripper motion)."""
        ids = self._ids[self.gripper]
        rng = self.model.actuator_ctrlrange[ids.finger_act]
        q = self.data.qpos[ids.finger_qpos]
        self.data.ctrl[ids.finger_act] = np.clip(q, rng[:, 0], rng[:, 1])
        self.gripper_command = "hold"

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
        return pinhole(self.camera_fovy(), width, height)

    def camera_fovy(self) -> float:
        """gripper_cam's vertical field of view (degrees), from the mounted gripper's model."""
        return float(self.model.cam_fovy[self._ids[self.gripper].cam])

    def camera_model(self, width: int = IMAGE_SIZE[0], height: int = IMAGE_SIZE[1]) -> CameraModel:
        """The contract's CameraModel of gripper_cam now (intrinsics and world pose)."""
        pos, rot = self.camera_pose()
        return camera_model(list(pos), list(rot.ravel()), width, height, self.camera_fovy())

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


__all__ = [
    "ALL_OBJECTS",
    "ARM_JOINTS",
    "ASSETS",
    "CAMERA",
    "DISTRACTORS",
    "FINGER_CLEARANCE",
    "GRIPPERS",
    "IMAGE_SIZE",
    "MAX_DISTRACTORS",
    "OBJECT_CLASSES",
    "OBJECT_GAP",
    "OBJECT_SPECS",
    "OBSERVATION_Z",
    "PARK_X",
    "TABLE_TOP_Z",
    "WORKSPACE",
    "ObjectState",
    "SceneInfo",
    "SceneSpec",
    "World",
    "build_spec",
    "draw_scene",
    "min_distance",
    "wrap_angle",
]
