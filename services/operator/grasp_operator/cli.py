"""The ``grasp`` CLI: talks to whichever stack is running (local processes or compose).

Exit codes: 0 success, 1 the request failed (error reply, the action did not succeed, or
``status`` finds no live service), 2 bad usage, 3 the bus did not answer (timeout, zero replies: is the stack up?).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh
from grasp_bus import keys
from grasp_bus.client import alive_instances, call_retry
from grasp_bus.config import add_zenoh_args, config_from_args
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import CaptureRequest, Frame, ResetRequest, SceneReply

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_NO_BUS = 0, 1, 2, 3


def _exit_code(err: BusError) -> int:
    return EXIT_NO_BUS if err.code in (ErrorCode.TIMEOUT, ErrorCode.NO_REPLY) else EXIT_FAILED


def cmd_status(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Which services are alive, from their liveliness tokens."""
    out = {}
    for svc in keys.SERVICES:
        if svc == "operator":
            continue
        inst = alive_instances(session, svc, timeout=args.timeout)
        out[svc] = {"alive": bool(inst), "instances": [k.rsplit("/", 1)[-1] for k in inst]}
    return out


def cmd_reset(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """A new scene from a seed."""
    req = ResetRequest(seed=args.seed, gripper=args.gripper, distractors=args.distractors)
    rep = call_retry(session, keys.SIM_RESET, req, SceneReply, timeout=args.timeout)
    return {
        "seed": rep.seed,
        "gripper": rep.gripper,
        "objects": rep.objects,
        "distractors": rep.distractors,
    }


def cmd_snapshot(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Save the current camera frame as a PNG."""
    import cv2

    frame = call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=args.timeout)
    rgb = frame.image.to_array()
    if not cv2.imwrite(args.out, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise BusError(ErrorCode.FAILED, f"could not write {args.out}")
    return {
        "out": args.out,
        "seq": frame.seq,
        "sim_time": frame.sim_time,
        "width": frame.image.width,
        "height": frame.image.height,
        "camera_position": frame.camera.position,
        "scene_seed": frame.scene_seed,
    }


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags and subcommands."""
    p = argparse.ArgumentParser(prog="grasp", description="zgrasp operator CLI")
    p.add_argument("--json", action="store_true", help="print results as one JSON object")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply")
    add_zenoh_args(p)
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("status", help="which services are alive").set_defaults(fn=cmd_status)
    r = sub.add_parser("reset", help="new scene from a seed")
    r.add_argument("--seed", type=int, required=True)
    r.add_argument("--gripper", choices=["two", "three"], default=None)
    r.add_argument("--distractors", type=int, default=0)
    r.set_defaults(fn=cmd_reset)
    s = sub.add_parser("snapshot", help="save the current camera frame as a PNG")
    s.add_argument("out", help="output PNG path")
    s.set_defaults(fn=cmd_snapshot)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run one CLI command; see the module docstring for exit codes."""
    args = build_parser().parse_args(argv)
    if args.connect_timeout is None:
        args.connect_timeout = args.timeout
    try:
        session = zenoh.open(config_from_args(args))
    except zenoh.ZError as err:
        print(f"grasp: cannot reach the zenoh router: {err}", file=sys.stderr)
        return EXIT_NO_BUS
    t0 = time.monotonic()
    try:
        result = args.fn(session, args)
    except BusError as err:
        if args.json:
            print(
                json.dumps({"ok": False, "error": {"code": str(err.code), "message": err.message}})
            )
        print(f"grasp {args.cmd}: {err.message} [{err.code}]", file=sys.stderr)
        return _exit_code(err)
    finally:
        session.close()
    result["elapsed_s"] = round(time.monotonic() - t0, 3)
    if args.json:
        print(json.dumps({"ok": True, **result}))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    if args.cmd == "status" and not any(v["alive"] for v in result.values() if isinstance(v, dict)):
        print("grasp status: no zgrasp service is alive on this router", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
