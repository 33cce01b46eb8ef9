"""Benchmarks and fault tooling, apart from the user commands: ``grasp bench pick|faults``.

pick: seeded picks of every object with every gripper (grasp_operator.bench.pick);
faults: the fault matrix on a stack of its own (grasp_operator.bench.faults), with network
namespaces where this machine allows them (grasp_operator.bench.netns).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from grasp_operator.bench.faults import FaultOptions
    from grasp_operator.bench.pick import PickBenchOptions


def options(args: argparse.Namespace) -> PickBenchOptions | FaultOptions:
    """The flags as the bench's typed options; a value they refuse raises ValueError."""
    from grasp_operator.bench.faults import SIGNALS, TARGETS, FaultOptions
    from grasp_operator.bench.pick import PickBenchOptions

    if args.what == "faults":
        return FaultOptions(
            seed=args.seed, at=args.at, strike=args.strike, resume_after=args.resume_after,
            targets=_names(args.targets, TARGETS), signals=_names(args.signals, SIGNALS),
            detector=args.detector, hung_after=args.hung_after,
            replica_picks=args.replica_picks, netns=args.netns,
        )  # fmt: skip
    return PickBenchOptions(
        episodes_per_case=args.episodes_per_case, seed=args.seed,
        pick_timeout=args.pick_timeout, timeout=args.timeout,
        progress_bar=not args.no_progress, connect=args.connect, secure=args.secure,
    )  # fmt: skip


def run(opts: PickBenchOptions | FaultOptions) -> dict:
    """Seeded picks or the fault matrix; each manages its own session (and maybe a stack)."""
    from grasp_operator.bench.faults import FaultOptions, bench_faults
    from grasp_operator.bench.pick import bench_pick

    return bench_faults(opts) if isinstance(opts, FaultOptions) else bench_pick(opts)


def _names(flag: str | None, default: object) -> list[str]:
    return [n for n in flag.split(",") if n] if flag else list(default)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """``grasp bench``: its flags, the fault matrix's in a group of their own."""
    b = sub.add_parser("bench", help="benchmarks against the stack (starts one if none runs)")
    b.add_argument("what", choices=["pick", "faults"])
    b.add_argument("--episodes-per-case", type=int, default=5)
    b.add_argument("--seed", type=int, default=1000, help="held-out scene seeds start here")
    b.add_argument("--pick-timeout", type=float, default=120.0)
    b.add_argument("--no-progress", action="store_true")
    add_fault_args(b.add_argument_group("faults (grasp bench faults)"))


def add_fault_args(f: argparse._ArgumentGroup) -> None:
    """The flags of ``grasp bench faults`` (see grasp_operator.bench.faults)."""
    f.add_argument("--at", type=float, default=2.5, help="seconds into the pick to inject")
    f.add_argument(
        "--strike",
        choices=["stage", "time"],
        default="stage",
        help="stage: the detector and angle as the second look begins; time: all at --at",
    )
    f.add_argument("--resume-after", type=float, default=20.0, help="SIGCONT after S s")
    f.add_argument("--targets", default=None, help="comma-separated (default: all five)")
    f.add_argument("--signals", default=None, help="KILL,STOP (default: both)")
    f.add_argument("--detector", choices=["faster-rcnn", "classic"], default="faster-rcnn")
    f.add_argument(
        "--hung-after",
        type=float,
        default=30.0,
        help="the bench stack's hung timeout (longer than --resume-after, so resumes happen)",
    )
    f.add_argument(
        "--replica-picks",
        type=int,
        default=10,
        help="picks with one of two detector replicas frozen (0: skip)",
    )
    f.add_argument(
        "--netns",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also the detector and the sim behind a cut veth link (needs root)",
    )
