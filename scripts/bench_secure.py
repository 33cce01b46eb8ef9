"""The secure mode's cost, open vs secure side by side in one run (prints one JSON object).

Detect latency: an open and a secure bus (each its own router and detector) up at once, the
same captured frame sent to each in turn, query after query, so both see the same machine
load. Pick cycle time: `grasp bench pick` on its own stack, open then secure, with a fresh
`grasp certs` directory.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from grasp_operator.certs import make_certs


def _run(argv: list[str]) -> dict:
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _pct(v: list[float], q: float) -> float:
    return round(float(np.percentile(v, q)), 2)


def interleaved_detect(certs: Path, n: int) -> dict:
    """Detect round trips on an open and a secure bus, alternating query by query."""
    import zenoh

    from grasp_bus import keys
    from grasp_bus.messages import CaptureRequest, DetectReply, DetectRequest, Frame
    from grasp_ops.launch import start_router, start_service
    from grasp_runtime.client import call_retry
    from grasp_runtime.config import make_config

    tmp = tempfile.mkdtemp(prefix="grasp-secure-detect-")
    procs, sessions, out = [], {}, {}
    try:
        for mode, sec in (("open", None), ("secure", str(certs))):
            ep, router = start_router(f"{tmp}/router-{mode}.log", sec)
            procs.append(router)
            if mode == "open":
                sim = start_service("grasp_sim.main", ep, "sim", ["--rate", "0"], tmp)
            det = start_service("grasp_detector.main", ep, "detector", [], tmp, secure=sec)
            procs.append(det)
            sessions[mode] = zenoh.open(make_config(connect=[ep], connect_timeout=10, secure=sec))
            if mode == "open":
                frame = call_retry(sessions[mode], keys.SIM_CAPTURE, CaptureRequest(), Frame)
                sim.stop()
        req = DetectRequest.for_frame(frame)  # with its camera: the served, metric pipeline
        rtt: dict[str, list[float]] = {"open": [], "secure": []}
        bus: dict[str, list[float]] = {"open": [], "secure": []}
        for i in range(n + 20):
            for mode, s in sessions.items():
                t = time.perf_counter()
                r = call_retry(s, keys.DETECTOR_DETECT, req, DetectReply, timeout=10.0)
                ms = (time.perf_counter() - t) * 1000
                if i >= 20:  # warm-up
                    rtt[mode].append(ms)
                    bus[mode].append(ms - r.inference_ms)
        for mode in sessions:
            out[mode] = {
                "queries": len(rtt[mode]),
                "detect_ms_p50": _pct(rtt[mode], 50),
                "detect_ms_p99": _pct(rtt[mode], 99),
                "bus_ms_p50": _pct(bus[mode], 50),
            }
    finally:
        for s in sessions.values():
            s.close()
        for p in reversed(procs):
            p.stop()
    return out


def main() -> int:
    """Measure both modes and print them side by side."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--queries", type=int, default=500, help="detect queries per mode")
    p.add_argument("--episodes-per-case", type=int, default=2, help="picks per object/gripper")
    args = p.parse_args()
    certs = Path(tempfile.mkdtemp(prefix="grasp-secure-bench-")) / "certs"
    make_certs(certs)
    py = sys.executable
    result: dict = interleaved_detect(certs, args.queries)
    for mode, extra in (("open", []), ("secure", ["--secure", str(certs)])):
        pick = _run(
            [
                py,
                "-m",
                "grasp_operator",
                *extra,
                "--json",
                "bench",
                "pick",
                "--no-progress",
                "--episodes-per-case",
                str(args.episodes_per_case),
                "--seed",
                "60000",
            ]
        )
        result[mode] |= {
            "pick_success_rate": pick["success_rate"],
            "pick_cycle_s_p50": pick["cycle_s_p50"],
            "pick_cycle_s_p95": pick["cycle_s_p95"],
        }
    o, s = result["open"], result["secure"]
    result["secure_minus_open"] = {
        "detect_ms_p50": round(s["detect_ms_p50"] - o["detect_ms_p50"], 2),
        "detect_ms_p99": round(s["detect_ms_p99"] - o["detect_ms_p99"], 2),
        "bus_ms_p50": round(s["bus_ms_p50"] - o["bus_ms_p50"], 2),
        "pick_cycle_s_p50": round(s["pick_cycle_s_p50"] - o["pick_cycle_s_p50"], 3),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
