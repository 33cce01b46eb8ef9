"""Time-optimal, jerk-limited joint trajectories with Ruckig, sampled at the control rate.

``plan()`` is a pure function (no bus): start and goal at rest, the robot's limits, a sample
period. Every Ruckig result other than Working/Finished is an error the caller sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from grasp_robotics.kinematics import Scara


@dataclass(frozen=True)
class Limits:
    """Per-joint velocity, acceleration and jerk limits."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @classmethod
    def from_scara(cls, kin: Scara, scale: float = 1.0) -> Limits:
        """The arm's limits from its description, optionally scaled down (0 < scale <= 1)."""
        return cls(kin.max_velocity * scale, kin.max_acceleration * scale, kin.max_jerk * scale)


@dataclass(frozen=True)
class Plan:
    """A sampled trajectory: ``points[i]`` is the setpoint at ``i * dt``."""

    points: np.ndarray
    dt: float
    duration: float


class PlanningError(ValueError):
    """Ruckig refused the input or could not compute a trajectory."""


_OTG: dict[int, tuple[Ruckig, InputParameter, Trajectory]] = {}


def _otg(dofs: int) -> tuple[Ruckig, InputParameter, Trajectory]:
    if dofs not in _OTG:
        _OTG[dofs] = (Ruckig(dofs), InputParameter(dofs), Trajectory(dofs))
    return _OTG[dofs]


def plan(start: np.ndarray, goal: np.ndarray, limits: Limits, dt: float) -> Plan:
    """Rest-to-rest time-optimal trajectory from start to goal, sampled every dt (both ends in)."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    if start.shape != goal.shape or start.ndim != 1:
        raise PlanningError(f"start {start.shape} and goal {goal.shape} must be equal 1-D shapes")
    if not (np.isfinite(start).all() and np.isfinite(goal).all()):
        raise PlanningError("start or goal contains NaN or infinity")
    otg, inp, traj = _otg(len(start))
    inp.current_position = start.tolist()
    inp.current_velocity = [0.0] * len(start)
    inp.current_acceleration = [0.0] * len(start)
    inp.target_position = goal.tolist()
    inp.target_velocity = [0.0] * len(start)
    inp.target_acceleration = [0.0] * len(start)
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise PlanningError(f"Ruckig failed: {result.name} for {start.round(4)} -> {goal.round(4)}")
    duration = float(traj.duration)
    n = int(np.ceil(duration / dt - 1e-9))
    points = np.empty((n + 1, len(start)))
    for i in range(n):
        points[i] = traj.at_time(i * dt)[0]
    points[n] = goal
    return Plan(points=points, dt=dt, duration=duration)


def hold(q: np.ndarray, seconds: float, dt: float) -> Plan:
    """Stay at q for ``seconds`` (a trajectory of identical points)."""
    n = max(1, int(round(seconds / dt)))
    return Plan(
        points=np.repeat(np.asarray(q, dtype=float)[None], n + 1, axis=0), dt=dt, duration=n * dt
    )


def chain(*plans: Plan) -> tuple[Plan, list[int]]:
    """Plans back to back as one trajectory (each must start where the one before ended).

    Returns the joined plan and, per part, the index of its first new point: a gripper event
    at that index acts once the parts before it are done (see ExecuteRequest.gripper).
    """
    if not plans:
        raise PlanningError("chain() needs at least one plan")
    dt = plans[0].dt
    pts, starts = [plans[0].points], [0]
    n = len(plans[0].points)
    for p in plans[1:]:
        if abs(p.dt - dt) > 1e-12:
            raise PlanningError(f"cannot chain plans sampled at {dt} s and {p.dt} s")
        gap = np.abs(p.points[0] - pts[-1][-1]).max()
        if gap > 1e-6:
            raise PlanningError(f"plan starts {gap:.2e} away from where the one before ended")
        starts.append(n)
        pts.append(p.points[1:])
        n += len(p.points) - 1
    return Plan(points=np.concatenate(pts), dt=dt, duration=sum(p.duration for p in plans)), starts
