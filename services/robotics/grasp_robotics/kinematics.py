"""SCARA (RRP + wrist roll) kinematics and min-jerk timing, driven only by the description.

The description is the sim's typed ``grasp_bus.messages.RobotDescription`` (what
``grasp_sim.world.World.description()`` returns and grasp/sim/<version>/robot carries), so
the planner and the simulator share one source of truth instead of hard-coded geometry.
Joint order everywhere: shoulder, elbow, lift, wrist.

Conventions:
    x = bx + l1 cos(q1) + l2 cos(q1 + q2),  y = by + l1 sin(q1) + l2 sin(q1 + q2)
    z = tcp_z0 + lift_sign * q3             (TCP height)
    yaw = q1 + q2 + q4 + yaw_offset         (tool x axis about world z)
    elbow "right": q2 >= 0 (seen from above, the elbow lies right of the base-to-TCP line);
    elbow "left":  q2 <= 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from grasp_bus.messages import RobotDescription

_TOL = 1e-9


def wrap_angle(a: float) -> float:
    """Wrap an angle into [-pi, pi) so yaw comparisons are unambiguous."""
    return float((a + math.pi) % (2.0 * math.pi) - math.pi)


@dataclass(frozen=True)
class JointLimits:
    """Position and motion limits of one joint (rad or m)."""

    name: str
    kind: str
    lower: float
    upper: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float


class Scara:
    """Forward/inverse kinematics of the zgrasp SCARA arm."""

    def __init__(
        self,
        l1: float,
        l2: float,
        base_xy: Sequence[float],
        tcp_z0: float,
        lift_sign: float,
        yaw_offset: float,
        joints: Sequence[JointLimits],
    ) -> None:
        self.l1 = float(l1)
        self.l2 = float(l2)
        self.base_xy = np.asarray(base_xy, dtype=float).reshape(2)
        self.tcp_z0 = float(tcp_z0)
        self.lift_sign = float(lift_sign)
        self.yaw_offset = float(yaw_offset)
        self.joints = tuple(joints)
        if len(self.joints) != 4:
            raise ValueError(f"expected 4 arm joints, got {len(self.joints)}")
        self.lower = np.array([j.lower for j in self.joints])
        self.upper = np.array([j.upper for j in self.joints])
        self.max_velocity = np.array([j.max_velocity for j in self.joints])
        self.max_acceleration = np.array([j.max_acceleration for j in self.joints])
        self.max_jerk = np.array([j.max_jerk for j in self.joints])

    @classmethod
    def from_description(cls, desc: RobotDescription) -> Scara:
        """Build from the sim's RobotDescription so nothing about the arm is hard-coded."""
        joints = [
            JointLimits(
                name=j.name,
                kind=j.kind,
                lower=j.lower,
                upper=j.upper,
                max_velocity=j.max_velocity,
                max_acceleration=j.max_acceleration,
                max_jerk=j.max_jerk,
            )
            for j in desc.joints
        ]
        g = desc.geometry
        return cls(
            l1=g.l1,
            l2=g.l2,
            base_xy=g.base_xy,
            tcp_z0=g.tcp_z0,
            lift_sign=g.lift_sign,
            yaw_offset=g.yaw_offset,
            joints=joints,
        )

    # ------------------------------------------------------------------ geometry
    def z_range(self) -> tuple[float, float]:
        """TCP height range given the lift limits."""
        a = self.tcp_z0 + self.lift_sign * self.lower[2]
        b = self.tcp_z0 + self.lift_sign * self.upper[2]
        return min(a, b), max(a, b)

    def fk(self, q: np.ndarray) -> tuple[float, float, float, float]:
        """TCP x, y, z and tool yaw (wrapped to [-pi, pi)) for arm joints q."""
        q1, q2, q3, q4 = (float(v) for v in np.asarray(q, dtype=float)[:4])
        x = self.base_xy[0] + self.l1 * math.cos(q1) + self.l2 * math.cos(q1 + q2)
        y = self.base_xy[1] + self.l1 * math.sin(q1) + self.l2 * math.sin(q1 + q2)
        z = self.tcp_z0 + self.lift_sign * q3
        return float(x), float(y), float(z), wrap_angle(q1 + q2 + q4 + self.yaw_offset)

    def within_limits(self, q: np.ndarray) -> bool:
        """True when every arm joint lies inside its range (tiny tolerance for round-off)."""
        q = np.asarray(q, dtype=float)[:4]
        return bool(np.all(q >= self.lower - 1e-9) and np.all(q <= self.upper + 1e-9))

    def _in_range(self, i: int, v: float) -> bool:
        return self.lower[i] - _TOL <= v <= self.upper[i] + _TOL

    def _angle_in_range(self, i: int, a: float) -> float | None:
        """Representative of angle a (mod 2pi) inside joint i's range, closest to 0; else None."""
        best = None
        for k in (-2, -1, 0, 1, 2):
            v = a + 2.0 * math.pi * k
            if self._in_range(i, v) and (best is None or abs(v) < abs(best)):
                best = v
        return best

    def wrist_for_yaw(self, q1: float, q2: float, yaw: float, yaw_symmetry: float) -> float | None:
        """Wrist angle closest to 0 within limits that gives yaw + k*yaw_symmetry; None if none.

        yaw_symmetry <= 0 means the grasp does not care about yaw: wrist 0 (or nearest in range).
        """
        if yaw_symmetry <= 0.0:
            return float(np.clip(0.0, self.lower[3], self.upper[3]))
        base = yaw - q1 - q2 - self.yaw_offset
        n = int(math.ceil(2.0 * math.pi / yaw_symmetry)) + 1
        best = None
        for k in range(-n, n + 1):
            v = self._angle_in_range(3, base + k * yaw_symmetry)
            if v is not None and (best is None or abs(v) < abs(best)):
                best = v
        return best

    def ik(
        self,
        x: float,
        y: float,
        z: float,
        yaw: float,
        elbow: str = "auto",
        yaw_symmetry: float = 2.0 * math.pi,
        q_ref: np.ndarray | None = None,
    ) -> np.ndarray:
        """Arm joints (4,) putting the TCP at (x, y, z) with tool yaw (mod yaw_symmetry).

        elbow: "right" (q2 >= 0), "left" (q2 <= 0) or "auto" (the in-limit solution closest to
        q_ref when given, otherwise "right" first). Raises ValueError("... unreachable: ...").
        """
        if elbow not in ("auto", "left", "right"):
            raise ValueError(f"elbow must be 'auto', 'left' or 'right', got {elbow!r}")
        target = f"target ({x:.4f}, {y:.4f}, {z:.4f}, yaw {yaw:.3f})"
        lift = (z - self.tcp_z0) / self.lift_sign
        if not self._in_range(2, lift):
            zmin, zmax = self.z_range()
            raise ValueError(
                f"{target} unreachable: height limit, z={z:.4f} outside [{zmin:.4f}, {zmax:.4f}]"
            )
        dx, dy = x - self.base_xy[0], y - self.base_xy[1]
        r = math.hypot(dx, dy)
        rmin, rmax = abs(self.l1 - self.l2), self.l1 + self.l2
        if r > rmax + 1e-9 or r < rmin - 1e-9:
            raise ValueError(
                f"{target} unreachable: outside reach annulus [{rmin:.4f}, {rmax:.4f}] m "
                f"(r={r:.4f})"
            )
        c2 = (r * r - self.l1**2 - self.l2**2) / (2.0 * self.l1 * self.l2)
        a2 = math.acos(max(-1.0, min(1.0, c2)))
        sides = {"right": a2, "left": -a2}
        wanted = ("right", "left") if elbow == "auto" else (elbow,)
        solutions: list[tuple[str, np.ndarray]] = []
        reasons: list[str] = []
        for side in wanted:
            q2 = sides[side]
            q1_raw = math.atan2(dy, dx) - math.atan2(
                self.l2 * math.sin(q2), self.l1 + self.l2 * math.cos(q2)
            )
            if not self._in_range(1, q2):
                reasons.append(
                    f"{side} elbow: elbow joint limit ({math.degrees(q2):.1f} deg outside "
                    f"[{math.degrees(self.lower[1]):.1f}, {math.degrees(self.upper[1]):.1f}])"
                )
                continue
            q1 = self._angle_in_range(0, q1_raw)
            if q1 is None:
                reasons.append(
                    f"{side} elbow: shoulder joint limit ({math.degrees(wrap_angle(q1_raw)):.1f}"
                    f" deg outside [{math.degrees(self.lower[0]):.1f}, "
                    f"{math.degrees(self.upper[0]):.1f}])"
                )
                continue
            q4 = self.wrist_for_yaw(q1, q2, yaw, yaw_symmetry)
            if q4 is None:
                reasons.append(f"{side} elbow: wrist joint limit for yaw {yaw:.3f}")
                continue
            solutions.append((side, np.array([q1, q2, lift, q4], dtype=float)))
        if not solutions:
            raise ValueError(f"{target} unreachable: " + "; ".join(reasons))
        if elbow == "auto" and q_ref is not None and len(solutions) > 1:
            ref = np.asarray(q_ref, dtype=float)[:4]
            w = np.array([1.0, 1.0, 0.0, 0.3])
            solutions.sort(key=lambda s: float(np.sum(w * (s[1] - ref) ** 2)))
        return solutions[0][1]

    def reachable(self, x: float, y: float, z: float, yaw: float) -> bool:
        """True when ik finds an in-limit solution for the pose (any elbow)."""
        try:
            self.ik(x, y, z, yaw)
        except ValueError:
            return False
        return True

    # ------------------------------------------------------------------ timing
    def min_jerk_duration(self, q0: np.ndarray, q1: np.ndarray, scale: float = 1.0) -> float:
        """Shortest quintic duration keeping every joint within velocity/accel/jerk limits.

        scale in (0, 1] slows the motion down (limits multiplied by scale).
        """
        d = np.abs(np.asarray(q1, dtype=float)[:4] - np.asarray(q0, dtype=float)[:4])
        s = float(scale)
        t_v = 1.875 * d / (self.max_velocity * s)
        t_a = np.sqrt(5.7735 * d / (self.max_acceleration * s))
        t_j = np.cbrt(60.0 * d / (self.max_jerk * s))
        return float(np.max(np.concatenate([t_v, t_a, t_j])))


def min_jerk(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float, duration: float) -> np.ndarray:
    """Quintic (min-jerk) interpolation q(t) from q0 to q1, zero vel/acc at both ends.

    t may be a scalar or an array of times; the result has shape (len(t), dof) or (dof,).
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    tt = np.asarray(t, dtype=float)
    s = np.clip(tt / duration, 0.0, 1.0) if duration > 0 else np.ones_like(tt)
    h = 10.0 * s**3 - 15.0 * s**4 + 6.0 * s**5
    return q0 + np.multiply.outer(h, q1 - q0)
