"""grasp-planner entry point: serve picks until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging

from grasp_runtime.config import add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import serve_until_signal

log = logging.getLogger("grasp-planner")


def build_parser() -> argparse.ArgumentParser:
    """The service's flags (zenoh flags included)."""
    p = argparse.ArgumentParser(prog="grasp-planner", description="zgrasp pick planner")
    p.add_argument("--detect-timeout", type=float, default=3.0, help="seconds per detect call")
    p.add_argument("--angle-timeout", type=float, default=3.0, help="seconds per angle call")
    p.add_argument("--sim-timeout", type=float, default=10.0, help="seconds per sim call")
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="fraction (0-1] of the robot's velocity/acceleration/jerk limits to use",
    )
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run grasp-planner."""
    args = build_parser().parse_args(argv)
    setup_logging()
    if not 0 < args.speed <= 1:
        log.error("--speed must be in (0, 1], got %s", args.speed)
        return 2
    from grasp_planner.pick import Timeouts
    from grasp_planner.service import PlannerService

    t = Timeouts()
    t.detect, t.angle, t.sim = args.detect_timeout, args.angle_timeout, args.sim_timeout
    return serve_until_signal(
        config_from_args(args, "planner"),
        lambda session: PlannerService(session, t, args.speed),
        "grasp-planner",
    )


if __name__ == "__main__":
    raise SystemExit(main())
