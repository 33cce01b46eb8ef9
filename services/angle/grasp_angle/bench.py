"""Benchmark grasp-angle: estimate-query latency over the bus and in-process inference time.

    python -m grasp_angle.bench --seconds 10 --json

Starts a router and a grasp-angle process on a free loopback port unless ``-e`` names a running
stack, sends frames with a synthetic box and its detector box (the service crops) one query at
a time and prints one JSON object.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import cv2
import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.messages import FRAME_SIZE, AngleReply, AngleRequest, Image
from grasp_ops.launch import Proc, start_router, start_service
from grasp_robotics.crops import CROP_SIZE
from grasp_runtime.client import call, call_retry
from grasp_runtime.config import make_config
from grasp_runtime.report import print_report


def synthetic_crop(angle_deg: float, size: int = CROP_SIZE) -> np.ndarray:
    """An RGB crop of a 2:1 box at ``angle_deg`` (grasp_robotics.crops convention) on a grey table."""
    img = np.full((size, size, 3), (120, 125, 118), np.uint8)
    t = np.radians(angle_deg)
    d, n = np.array([np.cos(t), -np.sin(t)]), np.array([np.sin(t), np.cos(t)])  # image y is down
    c = np.array([(size - 1) / 2.0] * 2)
    half_l, half_w = 0.36 * size, 0.18 * size
    pts = [c + a * half_l * d + b * half_w * n for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    cv2.fillPoly(
        img,
        [np.round(np.array(pts) * 16).astype(np.int32)],
        (200, 90, 40),
        lineType=cv2.LINE_AA,
        shift=4,
    )
    return img


def _pct(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {
        "n": int(a.size),
        "p50_ms": round(float(np.percentile(a, 50)), 3),
        "p99_ms": round(float(np.percentile(a, 99)), 3),
        "mean_ms": round(float(a.mean()), 3),
    }


def bus_latency(endpoint: str, seconds: float, input_kind: str) -> dict:
    """Sequential estimate queries for ``seconds``: round-trip latency percentiles.

    Each query is what the planner sends: a whole frame (FRAME_SIZE, rgb8) and the box of
    the object in it; the service cuts the crop (binarized for the binary model).
    """
    rng = np.random.default_rng(0)
    reqs = []
    for a in rng.uniform(0, 180, 32):
        frame = np.full((FRAME_SIZE, FRAME_SIZE, 3), (120, 125, 118), np.uint8)
        x, y = (int(v) for v in rng.integers(0, FRAME_SIZE - CROP_SIZE, 2))
        frame[y : y + CROP_SIZE, x : x + CROP_SIZE] = synthetic_crop(float(a))
        box = [x + 3.0, y + 3.0, x + CROP_SIZE - 3.0, y + CROP_SIZE - 3.0]
        reqs.append(AngleRequest(image=Image.from_array(frame), box=box, input=input_kind))
    with zenoh.open(make_config(connect=[endpoint], connect_timeout=10)) as s:
        model = call_retry(s, keys.ANGLE_ESTIMATE, reqs[0], AngleReply, timeout=10).model
        for r in reqs[:5]:  # warm-up, discarded
            call(s, keys.ANGLE_ESTIMATE, r, AngleReply)
        lat = []
        t_end = time.monotonic() + seconds
        i = 0
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            call(s, keys.ANGLE_ESTIMATE, reqs[i % len(reqs)], AngleReply)
            lat.append((time.perf_counter() - t0) * 1000)
            i += 1
    return {"input": input_kind, "model": model, **_pct(lat), "qps": round(len(lat) / seconds, 1)}


def inference_time(tta: str, threads: int = 1, repeats: int = 200) -> dict:
    """The RGB model's predict() on one crop, in process (what the service does per query)."""
    import torch

    from grasp_angle.model import DEFAULT_WEIGHTS, load_checkpoint
    from grasp_angle.presets import predict

    torch.set_num_threads(threads)
    m = load_checkpoint(DEFAULT_WEIGHTS["rgb"])
    x = synthetic_crop(30.0)[None]
    for _ in range(10):
        predict(m.net, x, tta=tta)
    ms = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predict(m.net, x, tta=tta)
        ms.append((time.perf_counter() - t0) * 1000)
    return {"tta": tta, "threads": threads, **_pct(ms)}


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_angle.bench", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--seconds", type=float, default=10.0, help="per input kind")
    p.add_argument("-e", "--connect", default=None, help="measure a running stack at ENDPOINT")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    started: list[Proc] = []
    endpoint = args.connect
    try:
        if endpoint is None:
            tmp = tempfile.mkdtemp(prefix="grasp-angle-bench-")
            endpoint, router = start_router()
            started.append(router)
            started.append(start_service("grasp_angle.main", endpoint, "angle", [], tmp))
        out = {"estimate": [bus_latency(endpoint, args.seconds, k) for k in ("rgb", "binary")]}
    finally:
        for proc in reversed(started):
            proc.stop()
    out["inference"] = [inference_time(t) for t in ("dihedral", "none")]
    print_report(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
