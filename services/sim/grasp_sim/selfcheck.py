"""Grasp physics self-check: ground-truth pose -> IK -> pick -> lift -> hold, per object/gripper.

Run as ``python -m grasp_sim.selfcheck --episodes-per-case N --seed S [--json]``. It proves that
the world's physics, kinematics and description are consistent enough for a planner: no vision
is involved, the object pose comes from the simulator.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time

import numpy as np

from grasp_robotics.grasping import (
    APPROACH_Z,
    HOLD_S,
    LIFT,
    SUCCESS_RISE,
    grasp_height,
    grasp_yaw,
    lift_for_height,
)
from grasp_robotics.kinematics import Scara, min_jerk
from grasp_sim.world import GRIPPERS, OBJECT_CLASSES, World

log = logging.getLogger(__name__)


def _scara(world: World) -> Scara:
    return Scara.from_description(world.description())


def move_joints(
    world: World,
    q_goal: np.ndarray,
    speed: float = 1.0,
    settle_tol: float = 1e-3,
    max_settle: float = 1.0,
    scara: Scara | None = None,
) -> float:
    """Min-jerk joint move from the current setpoint to q_goal at control_dt, then settle.

    The duration is the shortest that keeps every joint within the description's velocity,
    acceleration and jerk limits (times ``speed`` <= 1). Returns the simulated seconds used.
    """
    scara = scara or _scara(world)
    q0 = world.arm_target()
    q_goal = np.asarray(q_goal, dtype=float)
    dt = world.control_dt
    duration = scara.min_jerk_duration(q0, q_goal, scale=speed)
    n = max(1, math.ceil(duration / dt))
    traj = min_jerk(q0, q_goal, np.arange(1, n + 1) * dt, n * dt)
    for q in traj:
        world.set_arm_target(q)
        world.step(1)
    t = n * dt
    for _ in range(max(0, round(max_settle / dt))):
        err = np.abs(world.arm_q() - q_goal)
        if err.max() < settle_tol and np.abs(world.arm_qd()).max() < 0.02:
            break
        world.step(1)
        t += dt
    return t


def run_episode(world: World, seed: int, obj: str, gripper: str) -> dict:
    """One ground-truth pick of obj with gripper in scene seed; returns a result dict."""
    t0 = time.perf_counter()
    world.reset(seed, gripper)
    scara = _scara(world)
    desc = world.description()
    state = next(s for s in world.object_states() if s.name == obj)
    rest_z = float(state.pos[2])
    yaw, sym = grasp_yaw(desc, obj, state.yaw)
    x, y = float(state.pos[0]), float(state.pos[1])
    z_grasp = grasp_height(desc)
    result = {"seed": seed, "object": obj, "gripper": gripper, "success": False}
    try:
        q_above = scara.ik(x, y, APPROACH_Z, yaw, yaw_symmetry=sym, q_ref=world.arm_q())
        q_grasp = q_above.copy()
        q_grasp[2] = lift_for_height(desc, z_grasp)
        q_lift = q_grasp.copy()
        q_lift[2] += LIFT / desc.geometry.lift_sign
    except ValueError as exc:
        result["reason"] = str(exc)
        return result
    world.set_gripper("open")
    move_joints(world, q_above, scara=scara)
    move_joints(world, q_grasp, scara=scara)
    opening, held = world.actuate_gripper("close")
    move_joints(world, q_lift, scara=scara)
    world.step(round(HOLD_S / world.control_dt))
    sim_t = float(world.data.time)  # reset() starts the clock at 0
    final = next(s for s in world.object_states() if s.name == obj)
    rise = float(final.pos[2]) - rest_z
    held_after = world.held_object()
    warnings = world.warnings()
    result.update(
        success=bool(rise >= SUCCESS_RISE and held_after == obj and not warnings),
        rise=rise,
        held_at_close=held,
        held=held_after,
        opening=opening,
        sim_seconds=sim_t,
        wall_seconds=time.perf_counter() - t0,
        warnings=warnings,
    )
    if not result["success"]:
        result["reason"] = f"rise {rise:.3f} m, held {held_after!r}, warnings {warnings}"
    return result


def episode_seed(seed: int, case: int, episode: int) -> int:
    """Deterministic, distinct scene seed per (run seed, case index, episode)."""
    return int(seed) * 100_000 + case * 1_000 + episode


def run(episodes_per_case: int, seed: int, progress: bool = True) -> dict:
    """All object x gripper cases; returns the summary dict printed by the CLI."""
    from tqdm import tqdm

    world = World()
    cases = [(o, g) for o in OBJECT_CLASSES for g in GRIPPERS]
    by_case: dict[str, list[bool]] = {f"{o}/{g}": [] for o, g in cases}
    failures = []
    sim_s = 0.0
    t0 = time.perf_counter()
    bar = tqdm(total=len(cases) * episodes_per_case, disable=not progress, file=sys.stderr)
    for ci, (obj, grip) in enumerate(cases):
        for e in range(episodes_per_case):
            r = run_episode(world, episode_seed(seed, ci, e), obj, grip)
            by_case[f"{obj}/{grip}"].append(r["success"])
            sim_s += r.get("sim_seconds", 0.0)
            if not r["success"]:
                failures.append({k: r.get(k) for k in ("seed", "object", "gripper", "reason")})
                log.warning("failed: %s", failures[-1])
            bar.update(1)
    bar.close()
    wall = time.perf_counter() - t0
    n = sum(len(v) for v in by_case.values())
    ok = sum(sum(v) for v in by_case.values())
    return {
        "episodes": n,
        "success_rate": ok / n if n else 0.0,
        "by_case": {k: (sum(v) / len(v) if v else 0.0) for k, v in by_case.items()},
        "sim_seconds": sim_s,
        "wall_seconds": wall,
        "realtime_factor": sim_s / wall if wall > 0 else 0.0,
        "failures": failures,
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry: print one JSON object (--json) or a table; exit 1 below the success bars."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes-per-case", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    summary = run(args.episodes_per_case, args.seed, progress=not args.no_progress)
    if args.json:
        keys = (
            "episodes",
            "success_rate",
            "by_case",
            "sim_seconds",
            "wall_seconds",
            "realtime_factor",
        )
        print(json.dumps({k: summary[k] for k in keys}))
    else:
        print(f"{'case':28s} success")
        for k, v in summary["by_case"].items():
            print(f"{k:28s} {v:7.1%}")
        print(f"{'all':28s} {summary['success_rate']:7.1%}  ({summary['episodes']} episodes)")
        print(
            f"sim {summary['sim_seconds']:.1f} s, wall {summary['wall_seconds']:.1f} s, "
            f"real-time factor {summary['realtime_factor']:.1f}"
        )
    good = summary["success_rate"] >= 0.98 and min(summary["by_case"].values()) >= 0.95
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
