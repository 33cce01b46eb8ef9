"""A pick result as people read it: the CLI prints it, the console shows it."""

from __future__ import annotations

from grasp_bus.messages import GraspResult


def result_dict(res: GraspResult) -> dict:
    """A pick result as the CLI prints it (and the console shows it)."""
    return {
        "success": res.success,
        "object": res.object,
        "gripper": res.gripper,
        "position": res.position,
        "yaw_deg": res.yaw_deg,
        "held": res.held,
        "cycle_s": round(res.cycle_s, 3),
        "compute_ms": round(res.compute_ms, 1),
        "stages": [
            {
                "name": st.name,
                "duration_s": round(st.duration_s, 3),
                "ok": st.ok,
                "detail": st.detail,
            }
            for st in res.stages
        ],
        "error": None
        if res.error is None
        else {
            "code": res.error.code,
            "message": res.error.message,
            "stage": res.error.stage,
            "service": res.error.service,
        },
        "models": res.models,
        "bus": res.bus,
    }
