"""Benchmark grasp-sim: frames over the bus (fps, latency) and headless physics speed.

    python -m grasp_sim.bench --seconds 10 --json

Starts a router and a grasp-sim process on a free loopback port unless ``-e`` names a running
stack, subscribes to the frame stream and prints one JSON object.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.messages import Frame, decode
from grasp_ops.launch import Proc, start_router, start_service
from grasp_runtime.config import make_config
from grasp_runtime.report import print_report


def physics_speed(seconds: float = 20.0) -> dict:
    """Headless physics: simulated seconds per wall second while the arm moves."""
    from grasp_sim.world import World

    world = World()
    world.reset(0)
    q0 = world.observation_pose()
    steps = int(seconds / world.control_dt)
    t0 = time.perf_counter()
    for k in range(steps):
        q = q0.copy()
        q[0] += 0.3 * np.sin(2 * np.pi * 0.25 * k * world.control_dt)
        world.set_arm_target(q)
        world.step(1)
    wall = time.perf_counter() - t0
    return {
        "sim_seconds": seconds,
        "wall_seconds": round(wall, 3),
        "realtime_factor": round(seconds / wall, 1),
    }


def frame_stream(endpoint: str, seconds: float) -> dict:
    """Subscribe to frames for ``seconds`` and measure rate, latency and payload size."""
    lat, sizes, seqs = [], [], []
    lock = threading.Lock()

    def on_frame(sample: zenoh.Sample) -> None:
        now = time.time()
        raw = sample.payload.to_bytes()
        f = decode(raw, Frame)
        with lock:
            lat.append(now - f.stamp)
            sizes.append(len(raw))
            seqs.append(f.seq)

    with zenoh.open(make_config(connect=[endpoint], connect_timeout=10)) as s:
        sub = s.declare_subscriber(keys.SIM_FRAME, on_frame)
        time.sleep(1.0)  # warm-up, discarded
        with lock:
            lat.clear()
            sizes.clear()
            seqs.clear()
        t0 = time.monotonic()
        time.sleep(seconds)
        with lock:
            n, elapsed = len(lat), time.monotonic() - t0
            la = np.array(lat) * 1000
            dropped = (seqs[-1] - seqs[0] + 1 - n) if n else 0
        sub.undeclare()
    return {
        "frames": n,
        "fps": round(n / elapsed, 1),
        "latency_ms_p50": round(float(np.percentile(la, 50)), 2) if n else None,
        "latency_ms_p99": round(float(np.percentile(la, 99)), 2) if n else None,
        "frame_bytes": int(np.median(sizes)) if n else None,
        "dropped_by_seq": int(dropped),
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_sim.bench", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument(
        "--rate",
        type=float,
        default=-1,
        help="stream rate for the sim this bench starts; -1 = as fast as it renders",
    )
    p.add_argument("-e", "--connect", default=None, help="measure a running stack at ENDPOINT")
    p.add_argument("--no-physics", action="store_true", help="skip the headless physics run")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    started: list[Proc] = []
    endpoint = args.connect
    try:
        if endpoint is None:
            tmp = tempfile.mkdtemp(prefix="grasp-bench-")
            endpoint, router = start_router()
            started.append(router)
            started.append(
                start_service(
                    "grasp_sim.main",
                    endpoint,
                    "sim",
                    ["--rate", str(args.rate), "--pace", "fast"],
                    tmp,
                )
            )
        out = {"stream": frame_stream(endpoint, args.seconds), "rate_requested": args.rate}
    finally:
        for proc in reversed(started):
            proc.stop()
    if not args.no_physics:
        out["physics"] = physics_speed()
    print_report(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
