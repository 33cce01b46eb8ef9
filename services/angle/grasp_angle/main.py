"""grasp-angle entry point: load both models, open a session, serve until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging

from grasp_angle.model import DEFAULT_WEIGHTS
from grasp_angle.presets import DEFAULT_TTA, TTA_MODES
from grasp_runtime.config import add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import serve_until_signal

log = logging.getLogger("grasp-angle")


def build_parser() -> argparse.ArgumentParser:
    """The service's flags (zenoh flags included)."""
    p = argparse.ArgumentParser(
        prog="grasp-angle", description="zgrasp angle service: parallelepiped rotation from a crop"
    )
    p.add_argument(
        "--weights-rgb",
        default=str(DEFAULT_WEIGHTS["rgb"]),
        help="checkpoint of the RGB model (default: the shipped one)",
    )
    p.add_argument(
        "--weights-binary",
        default=str(DEFAULT_WEIGHTS["binary"]),
        help="checkpoint of the binary model (default: the shipped one)",
    )
    p.add_argument(
        "--tta",
        choices=list(TTA_MODES),
        default=DEFAULT_TTA,
        help="test-time augmentation (dihedral = the evaluated preset)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: the sim renderer and the detector share the cores)",
    )
    p.add_argument("--workers", type=int, default=2, help="queries answered in parallel")
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run grasp-angle."""
    args = build_parser().parse_args(argv)
    setup_logging()
    import torch

    from grasp_angle.model import CheckpointError
    from grasp_angle.service import AngleEstimator, AngleService, load_models

    torch.set_num_threads(args.threads)
    try:
        models = load_models({"rgb": args.weights_rgb, "binary": args.weights_binary})
    except CheckpointError as err:
        log.error("cannot start: %s", err)
        return 1
    for m in models.values():
        log.info("%s model %s from %s", m.input, m.model_id, m.path)
    estimator = AngleEstimator(models, tta=args.tta)
    return serve_until_signal(
        config_from_args(args, "angle"),
        lambda session: AngleService(session, estimator, workers=args.workers),
        "grasp-angle",
        f"tta {args.tta}, {args.threads} torch thread(s)",
    )


if __name__ == "__main__":
    raise SystemExit(main())
