"""Round trips and payload bytes per pick, from GraspResult.bus, on a local fast stack.

Twelve picks (every object with every gripper, without and with place-back) on seeds
20000+; prints one JSON line per pick and a summary line (max round trips per object).
"""

from __future__ import annotations

import json
import tempfile

import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    GRIPPER_NAMES,
    OBJECT_NAMES,
    GraspRequest,
    GraspResult,
    ResetRequest,
    SceneReply,
)
from grasp_ops.launch import free_port
from grasp_ops.stack import Stack, installed_services
from grasp_runtime.client import call_retry
from grasp_runtime.config import make_config


def main() -> int:
    """Start a stack, run the picks, print their traffic, stop the stack."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    stack = Stack(
        ep,
        installed_services(),
        {"sim": ["--pace", "fast", "--rate", "5"]},
        start_router=True,
        log_dir=tempfile.mkdtemp(prefix="grasp-trips-"),
    )
    stack.start(timeout=120)
    session = zenoh.open(make_config(connect=[ep], connect_timeout=10))
    worst: dict[str, int] = {}
    try:
        for place in (False, True):
            for i, obj in enumerate(OBJECT_NAMES):
                for g in GRIPPER_NAMES:
                    seed = 20000 + 10 * i + len(g)
                    call_retry(
                        session,
                        keys.SIM_RESET,
                        ResetRequest(seed=seed, gripper=g),
                        SceneReply,
                        timeout=30,
                    )
                    res = call_retry(
                        session,
                        keys.PLANNER_GRASP,
                        GraspRequest(object=obj, place_back=place),
                        GraspResult,
                        timeout=120,
                    )
                    row = {"object": obj, "gripper": g, "place_back": place, "seed": seed}
                    row |= {"success": res.success, **res.bus}
                    row["stages"] = [st.name for st in res.stages]
                    print(json.dumps(row), flush=True)
                    worst[obj] = max(worst.get(obj, 0), res.bus.get("calls", 0))
    finally:
        session.close()
        stack.stop()
    print(json.dumps({"round_trips_max": worst}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
