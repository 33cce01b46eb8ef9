"""The secure mode's cost, open vs secure side by side in one run (prints one JSON object).

Detect query latency (grasp_detector.bench: its own router, sim and detector) and pick cycle
time (grasp bench pick: its own stack), first on the open bus, then in secure mode with a
fresh `grasp certs` directory.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from grasp_operator.certs import make_certs


def _run(argv: list[str]) -> dict:
    out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    """Measure both modes and print them side by side."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="detect queries per mode")
    p.add_argument("--episodes-per-case", type=int, default=2, help="picks per object/gripper")
    args = p.parse_args()
    certs = Path(tempfile.mkdtemp(prefix="grasp-secure-bench-")) / "certs"
    make_certs(certs)
    py = sys.executable
    result: dict = {}
    for mode, extra in (("open", []), ("secure", ["--secure", str(certs)])):
        det = _run(
            [
                py,
                "-m",
                "grasp_detector.bench",
                "--json",
                "--seconds",
                str(args.seconds),
                "--iterations",
                "10",
                *extra,
            ]
        )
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
        result[mode] = {
            "detect_ms_p50": det["query"]["latency_ms_p50"],
            "detect_ms_p99": det["query"]["latency_ms_p99"],
            "pick_success_rate": pick["success_rate"],
            "pick_cycle_s_p50": pick["cycle_s_p50"],
            "pick_cycle_s_p95": pick["cycle_s_p95"],
        }
    o, s = result["open"], result["secure"]
    result["secure_minus_open"] = {
        "detect_ms_p50": round(s["detect_ms_p50"] - o["detect_ms_p50"], 2),
        "detect_ms_p99": round(s["detect_ms_p99"] - o["detect_ms_p99"], 2),
        "pick_cycle_s_p50": round(s["pick_cycle_s_p50"] - o["pick_cycle_s_p50"], 3),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
