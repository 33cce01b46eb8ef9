"""Benchmark Ruckig trajectory computation for the arm, in-process (no bus).

    python -m grasp_planner.bench --json

Random start/goal pairs inside the joint limits of the shipped robot description; times the
Ruckig calculation alone and with sampling at the control rate.
"""

from __future__ import annotations

import argparse
import time

import msgspec
import numpy as np

from grasp_bus.messages import RobotDescription
from grasp_planner.trajectory import Limits, _otg, plan
from grasp_robotics.kinematics import Scara
from grasp_runtime.report import print_report


def run(n: int, seed: int, desc: RobotDescription) -> dict:
    """Time n random plans; returns microsecond percentiles."""
    kin = Scara.from_description(desc)
    lim = Limits.from_scara(kin)
    dt = desc.control_dt
    rng = np.random.default_rng(seed)
    pairs = [
        (rng.uniform(kin.lower, kin.upper), rng.uniform(kin.lower, kin.upper)) for _ in range(n)
    ]
    from ruckig import Trajectory

    otg, inp, _ = _otg(4)
    traj = Trajectory(4)
    calc, full = [], []
    for q0, q1 in pairs:
        inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
        inp.max_velocity = lim.velocity.tolist()
        inp.max_acceleration = lim.acceleration.tolist()
        inp.max_jerk = lim.jerk.tolist()
        t0 = time.perf_counter()
        otg.calculate(inp, traj)
        calc.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        plan(q0, q1, lim, dt)
        full.append(time.perf_counter() - t0)
    c, f = np.array(calc) * 1e6, np.array(full) * 1e6
    return {
        "n": n,
        "trajectory_us_p50": round(float(np.percentile(c, 50)), 1),
        "trajectory_us_p99": round(float(np.percentile(c, 99)), 1),
        "sampled_us_p50": round(float(np.percentile(f, 50)), 1),
        "sampled_us_p99": round(float(np.percentile(f, 99)), 1),
        "mean_duration_s": round(
            float(np.mean([plan(a, b, lim, dt).duration for a, b in pairs[:100]])), 3
        ),
        "samples_per_plan_p50": int(
            np.median([len(plan(a, b, lim, dt).points) for a, b in pairs[:100]])
        ),
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_planner.bench", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--n", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--description",
        default=None,
        help="robot description JSON (default: the sim's, built in-process)",
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.description:
        with open(args.description, "rb") as f:
            desc = msgspec.json.decode(f.read(), type=RobotDescription)
    else:
        try:  # the sim builds the description in-process when it is installed alongside
            from grasp_sim.world import World
        except ImportError:
            p.error(
                "grasp-sim is not installed here: pass --description FILE (a robot description JSON)"
            )
        desc = World().description()
    out = run(args.n, args.seed, desc)
    print_report(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
