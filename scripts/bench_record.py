"""What recording costs a pick: cycle time with and without `grasp record` running (JSON).

One local stack (sim streaming at 15 Hz), the same seeded picks of every object and gripper
in rounds that alternate: without a recorder, then with `grasp record` writing every frame.
Besides the cycle times it reports what the recorder process itself spent: CPU seconds per
second recorded and per frame recorded (its user + system time, from wait4; frames
streamed faster or slower on a loaded machine change the first, not the second) and the
file size.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.messages import GraspRequest, GraspResult, ResetRequest, SceneReply
from grasp_ops.launch import free_port
from grasp_ops.stack import Stack, installed_services
from grasp_runtime.client import call_retry
from grasp_runtime.config import make_config


def picks(session: zenoh.Session, seeds: list[int]) -> list[float]:
    """Cycle times of one pick per seed (every object and gripper in turn)."""
    out = []
    for i, seed in enumerate(seeds):
        obj = ["cylinder", "parallelepiped", "toroid"][i % 3]
        grip = ["two", "three"][(i // 3) % 2]
        call_retry(session, keys.SIM_RESET, ResetRequest(seed=seed, gripper=grip), SceneReply)
        res = call_retry(
            session,
            keys.PLANNER_GRASP,
            GraspRequest(object=obj, place_back=False),
            GraspResult,
            timeout=120,
        )
        if not res.success:
            raise SystemExit(f"pick of the {obj} on seed {seed} failed: {res.error}")
        out.append(res.cycle_s)
    return out


def recorded_frames(path: str) -> int:
    """How many streamed frames the recording holds (from its summary's statistics)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    return sum(counts.get(i, 0) for i, c in summary.channels.items() if c.topic == keys.SIM_FRAME)


def main() -> int:
    """Alternate rounds with and without a recorder; print cycle p50s and the difference."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--picks", type=int, default=6, help="per round")
    p.add_argument("--pace", choices=["fast", "realtime"], default="realtime")
    args = p.parse_args()
    ep = f"tcp/127.0.0.1:{free_port()}"
    tmp = tempfile.mkdtemp(prefix="grasp-bench-record-")
    stack = Stack(
        ep, installed_services(), {"sim": ["--rate", "15", "--pace", args.pace]}, log_dir=tmp
    )
    stack.start(timeout=120)
    cycles: dict[str, list[float]] = {"without": [], "with": []}
    sizes, cpu, wall, frames = [], 0.0, 0.0, 0
    try:
        with zenoh.open(make_config(connect=[ep], connect_timeout=10)) as s:
            for r in range(args.rounds):
                seeds = [70_000 + 100 * r + i for i in range(args.picks)]
                cycles["without"] += picks(s, seeds)
                out = os.path.join(tmp, f"round{r}.mcap")
                rec = subprocess.Popen(
                    [sys.executable, "-m", "grasp_operator", "-e", ep, "record", out],
                    stdout=subprocess.PIPE,
                    text=True,
                )
                rec.stdout.readline()  # "recording into ..."
                t0 = time.monotonic()
                time.sleep(0.5)
                cycles["with"] += picks(s, seeds)
                rec.send_signal(signal.SIGINT)
                _, status, usage = os.wait4(rec.pid, 0)  # its rusage: what recording cost
                rec.returncode = os.waitstatus_to_exitcode(status)
                if rec.returncode != 0:
                    raise SystemExit(f"grasp record exited with {rec.returncode}")
                wall += time.monotonic() - t0
                cpu += usage.ru_utime + usage.ru_stime
                sizes.append(os.path.getsize(out))
                frames += recorded_frames(out)
    finally:
        stack.stop()
    p50 = {k: round(float(np.median(v)), 3) for k, v in cycles.items()}
    print(
        json.dumps(
            {
                "pace": args.pace,
                "picks_each": len(cycles["with"]),
                "cycle_s_p50": p50,
                "cost_pct": round(100 * (p50["with"] - p50["without"]) / p50["without"], 2),
                "recorder_cpu_s_per_s": round(cpu / wall, 3),
                "frames_recorded": frames,
                "recorder_cpu_ms_per_frame": round(1000 * cpu / max(frames, 1), 2),
                "mcap_mb_per_round": [round(x / 1e6, 1) for x in sizes],
                "mcap_mb_per_s": round(sum(sizes) / 1e6 / wall, 2),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
