"""``grasp bench pick``: seeded picks of every object with every gripper, success and timing.

Success is judged from ground truth after the pick (the object's centre is >= 8 cm above its
rest height and the gripper holds it), not from the planner's own report alone. When no
planner is alive on the bus, a local stack is started (physics as fast as possible) and
stopped afterwards.
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import (
    GRIPPER_NAMES,
    OBJECT_NAMES,
    GraspRequest,
    GraspResult,
    ResetRequest,
    RobotDescription,
    SceneReply,
    TruthReply,
)
from grasp_robotics.grasping import SUCCESS_RISE
from grasp_runtime import security
from grasp_runtime.client import alive_instances, call_retry
from grasp_runtime.config import DEFAULT_ENDPOINT, make_config

OBJECTS = OBJECT_NAMES
GRIPPERS = GRIPPER_NAMES
log = logging.getLogger("grasp-bench")


@dataclass
class PickBenchOptions:
    """``grasp bench pick``: ``episodes_per_case`` seeded picks per object and gripper.

    ``connect``/``secure``: the stack to use (as the CLI's -e and --secure); when no planner
    is alive there, a local stack is started and stopped afterwards.
    """

    episodes_per_case: int = 5
    seed: int = 1000
    pick_timeout: float = 120.0
    timeout: float = 10.0
    progress_bar: bool = False
    connect: list[str] | None = None
    secure: str | None = None

    def __post_init__(self) -> None:
        if self.episodes_per_case < 1:
            raise ValueError(f"episodes_per_case must be at least 1, got {self.episodes_per_case}")
        if self.pick_timeout <= 0 or self.timeout <= 0:
            raise ValueError("pick_timeout and timeout must be positive")


def episode_seed(seed: int, case: int, k: int) -> int:
    """Scene seed of episode k of case index ``case``."""
    return seed + 1000 * case + k


def _episodes(session: zenoh.Session, args: PickBenchOptions) -> dict:
    from tqdm import tqdm

    cases = [(o, g) for o in OBJECTS for g in GRIPPERS]
    n = args.episodes_per_case
    results: dict[str, list[bool]] = {f"{o}/{g}": [] for o, g in cases}
    cycles, computes, failures, looked = [], [], [], []
    traffic: dict[str, list[dict[str, int]]] = {o: [] for o in OBJECTS}
    bar = tqdm(total=n * len(cases), desc="picks", unit="pick", disable=not args.progress_bar)
    for c, (obj, grip) in enumerate(cases):
        for k in range(n):
            seed = episode_seed(args.seed, c, k)
            call_retry(
                session,
                keys.SIM_RESET,
                ResetRequest(seed=seed, gripper=grip),
                SceneReply,
                timeout=args.timeout,
            )
            desc = call_retry(session, keys.SIM_ROBOT, None, RobotDescription, timeout=args.timeout)
            rest_z = desc.object(obj).rest_z
            res = call_retry(
                session,
                keys.PLANNER_GRASP,
                GraspRequest(object=obj, place_back=False),
                GraspResult,
                timeout=args.pick_timeout,
            )
            truth = call_retry(session, keys.SIM_TRUTH, None, TruthReply, timeout=args.timeout)
            z = next(o.position[2] for o in truth.objects if o.name == obj)
            ok = bool(res.success and z - rest_z >= SUCCESS_RISE and res.held == obj)
            results[f"{obj}/{grip}"].append(ok)
            cycles.append(res.cycle_s)
            computes.append(res.compute_ms)
            traffic[obj].append(res.bus)
            again = [st.detail for st in res.stages if "found on look" in st.detail]
            if again:  # the first look missed it; a further one found it (grasp_planner.search)
                looked.append({"case": f"{obj}/{grip}", "seed": seed, "detail": again[0]})
            if not ok:
                why = res.error.message if res.error else f"object rose {z - rest_z:.3f} m"
                code = res.error.code if res.error else "not_lifted"
                failures.append(
                    {"case": f"{obj}/{grip}", "seed": seed, "code": code, "reason": why}
                )
                log.warning("seed %d %s/%s failed: %s", seed, obj, grip, why)
            bar.update(1)
    bar.close()
    total = sum(len(v) for v in results.values())
    return {
        "episodes": total,
        "success_rate": sum(sum(v) for v in results.values()) / max(total, 1),
        "by_case": {k: sum(v) / len(v) for k, v in results.items() if v},
        "cycle_s_p50": round(float(np.percentile(cycles, 50)), 3),
        "cycle_s_p95": round(float(np.percentile(cycles, 95)), 3),
        "compute_ms_p50": round(float(np.percentile(computes, 50)), 1),
        "compute_ms_p95": round(float(np.percentile(computes, 95)), 1),
        "bus_per_pick": _traffic(traffic),
        "failures": failures,
        "not_found_failures": sum(f["code"] == "not_found" for f in failures),
        "looked_again": looked,
    }


def _traffic(by_object: dict[str, list[dict[str, int]]]) -> dict:
    """The planner's bus round trips and payload bytes per pick, by object (GraspResult.bus)."""
    out = {}
    for obj, rows in by_object.items():
        if not rows:
            continue
        calls = [r.get("calls", 0) for r in rows]
        out[obj] = {
            "round_trips_p50": float(np.percentile(calls, 50)),
            "round_trips_max": int(max(calls)),
            "bytes_out_p50": int(np.percentile([r.get("bytes_out", 0) for r in rows], 50)),
            "bytes_in_p50": int(np.percentile([r.get("bytes_in", 0) for r in rows], 50)),
        }
    return out


def bench_pick(args: PickBenchOptions) -> dict:
    """Run the benchmark against a live stack, or a local one it starts and stops."""
    from grasp_ops.launch import free_port
    from grasp_ops.stack import Stack, installed_services

    secure = security.secure_dir(args.secure)
    default = security.DEFAULT_SECURE_ENDPOINT if secure else DEFAULT_ENDPOINT
    endpoint = (args.connect or [None])[0] or os.environ.get("GRASP_ZENOH_CONNECT") or default
    stack = None
    session = None
    try:
        try:
            session = zenoh.open(
                make_config(connect=[endpoint], connect_timeout=2.0, secure=secure)
            )
            if not alive_instances(session, "planner", timeout=2.0):
                session.close()
                session = None
        except zenoh.ZError:
            session = None
        if session is None:
            endpoint = f"{'tls/localhost' if secure else 'tcp/127.0.0.1'}:{free_port()}"
            log_dir = tempfile.mkdtemp(prefix="grasp-bench-")
            log.info(
                "no planner alive: starting a local stack on %s (logs in %s)", endpoint, log_dir
            )
            stack = Stack(
                endpoint,
                installed_services(),
                {"sim": ["--pace", "fast", "--rate", "5"]},
                start_router=True,
                log_dir=log_dir,
                secure=str(secure) if secure else None,
            )
            stack.start(timeout=120)
            session = zenoh.open(make_config(connect=[endpoint], connect_timeout=10, secure=secure))
        out = _episodes(session, args)
        out["stack"] = "started" if stack else f"existing ({endpoint})"
        out["secure"] = bool(secure)
        return out
    except BusError:
        raise
    finally:
        if session is not None:
            session.close()
        if stack is not None:
            stack.stop()
