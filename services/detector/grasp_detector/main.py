"""grasp-detector entry point: load the detector, open a session, serve until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import logging

from grasp_bus.messages import CameraModel
from grasp_detector.detect import (
    DEFAULT_SCORE_THRESHOLD,
    MODELS,
    TTA,
    FasterRCNNDetector,
    add_verifier_arg,
)
from grasp_runtime.config import add_zenoh_args, config_from_args
from grasp_runtime.logs import setup_logging
from grasp_runtime.server import serve_until_signal

log = logging.getLogger("grasp-detector")


def build_parser() -> argparse.ArgumentParser:
    """The service's flags (zenoh flags included)."""
    p = argparse.ArgumentParser(
        prog="grasp-detector",
        description="zgrasp detector service: cylinder, parallelepiped, toroid in a frame",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        default="faster-rcnn",
        help="faster-rcnn (the paper's) or classic (OpenCV segmentation + shape features)",
    )
    p.add_argument(
        "--weights", default=None, help="Faster R-CNN checkpoint (default: the shipped one)"
    )
    add_verifier_arg(p)
    p.add_argument(
        "--stream",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also detect on grasp/sim/v3/frame and publish on grasp/detector/v3/detections "
        "(off by default; detect queries always go first: a frame is skipped while one waits)",
    )
    p.add_argument(
        "--score-threshold",
        type=float,
        default=DEFAULT_SCORE_THRESHOLD,
        help="detections below this score are not reported",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (1: the sim renderer and the angle service share the cores)",
    )
    p.add_argument(
        "--stream-tta",
        choices=TTA,
        default="none",
        help="test-time views of the stream (Faster R-CNN): 'none' (the default) keeps it "
        "cheap at the camera's rate; detect queries, what the planner acts on, use --tta",
    )
    p.add_argument("--workers", type=int, default=2, help="queries answered in parallel")
    p.add_argument(
        "--max-frame-age",
        type=float,
        default=1.0,
        metavar="S",
        help="stream mode: drop frames older than S seconds (0 = never)",
    )
    add_zenoh_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run grasp-detector."""
    args = build_parser().parse_args(argv)
    setup_logging()
    if args.model == "faster-rcnn":
        import torch

        torch.set_num_threads(args.threads)
    import numpy as np

    from grasp_detector.detect import make_detector
    from grasp_detector.model import IMAGE_SIZE
    from grasp_detector.service import DetectorService

    errors: tuple[type[Exception], ...] = (ValueError,)
    if args.model == "faster-rcnn":
        from grasp_detector.checkpoint import CheckpointError

        errors = (CheckpointError, ValueError)
    try:
        detector = make_detector(
            args.model, args.weights, args.score_threshold, args.verifier, args.tta
        )
    except errors as err:
        log.error("cannot start: %s", err)
        return 1
    # warm-up (the first call is slow), through the verifier too: a camera above the table
    detector.detect(np.zeros((IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8), camera=_warmup_camera())
    log.info("model %s (score >= %.2f)", detector.model_id, args.score_threshold)
    stream_detector = (
        detector.with_tta(args.stream_tta) if isinstance(detector, FasterRCNNDetector) else detector
    )
    return serve_until_signal(
        config_from_args(args, "detector"),
        lambda session: DetectorService(
            session,
            detector,
            stream=args.stream,
            workers=args.workers,
            max_frame_age=args.max_frame_age,
            stream_detector=stream_detector,
        ),
        "grasp-detector",
        f"{args.model}, stream {'on' if args.stream else 'off'}, {args.threads} thread(s)",
    )


def _warmup_camera() -> CameraModel:
    """A camera looking straight down from a typical observation height (0.35 m).

    Only the warm-up uses it: its focal length is any plausible one (the image is black).
    """
    from grasp_detector.model import IMAGE_SIZE

    c = IMAGE_SIZE / 2
    return CameraModel(
        fx=float(IMAGE_SIZE), fy=float(IMAGE_SIZE), cx=c, cy=c, width=IMAGE_SIZE,
        height=IMAGE_SIZE, position=[0.0, 0.0, 0.35], rotation=[1, 0, 0, 0, 1, 0, 0, 0, 1],
    )  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
