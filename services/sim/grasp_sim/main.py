"""grasp-sim entry point: open a session, build the world, serve until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging

from grasp_bus.messages import GRIPPER_NAMES
from grasp_runtime.config import add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import serve_until_signal
from grasp_sim.catalogue import IMAGE_SIZE

log = logging.getLogger("grasp-sim")


def build_parser() -> argparse.ArgumentParser:
    """The service's flags (zenoh flags included)."""
    p = argparse.ArgumentParser(prog="grasp-sim", description="zgrasp MuJoCo simulator service")
    p.add_argument(
        "--rate",
        type=float,
        default=15.0,
        help="frame stream rate in Hz; 0 = no stream, negative = as fast as it renders",
    )
    p.add_argument(
        "--pace",
        choices=["realtime", "fast"],
        default="realtime",
        help="realtime for the live stack, fast (as fast as possible) for benchmarks",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the first scene")
    p.add_argument(
        "--gripper",
        choices=GRIPPER_NAMES,
        default=None,
        help="gripper of the first scene (default: drawn from the seed)",
    )
    p.add_argument(
        "--size", type=int, default=IMAGE_SIZE[0], help="image width and height in pixels"
    )
    p.add_argument(
        "--stream-encoding",
        choices=["rgb8", "jpeg"],
        default="rgb8",
        help="encoding of streamed frames (jpeg for slow links)",
    )
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run grasp-sim."""
    args = build_parser().parse_args(argv)
    setup_logging()
    from grasp_sim.service import SimService
    from grasp_sim.world import World

    world = World()
    world.reset(args.seed, gripper=args.gripper)
    return serve_until_signal(
        config_from_args(args, "sim"),
        lambda session: SimService(
            session,
            world,
            rate=args.rate,
            realtime=args.pace == "realtime",
            width=args.size,
            height=args.size,
            stream_encoding=args.stream_encoding,
            scene_seed=args.seed,
        ),
        "grasp-sim",
        f"{args.rate:.1f} Hz frames, {args.pace} pacing",
    )


if __name__ == "__main__":
    raise SystemExit(main())
