"""The ``grasp`` CLI: talks to whichever stack is running (local processes or compose).

Exit codes: 0 success, 1 the request failed (error reply, the action did not succeed, or
``status`` finds no live service), 2 bad usage, 3 the bus did not answer (no router within
the connect timeout, 2 s by default; a timeout; zero replies: is the stack up?).

A thin front end: each command is a row of COMMANDS (its handler, whether it needs a
session, how its result is printed); the work is in the library modules, which take typed
options (grasp_operator.acquire.AcquireOptions, RetrainOptions), as the console does.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    GRIPPER_NAMES,
    OBJECT_NAMES,
    CaptureRequest,
    Frame,
    GraspRequest,
    GraspResult,
    ResetRequest,
    SceneReply,
)
from grasp_operator import audit, bench, certs, console, record, replay, report, view
from grasp_operator.acquire import (
    FINE_TUNE_LR,
    AcquireOptions,
    RetrainOptions,
    acquire,
    retrain,
)
from grasp_operator.look import look
from grasp_operator.results import result_dict
from grasp_operator.status import StatusFailed, UsageError, cmd_status, print_status
from grasp_robotics.images import image_to_array
from grasp_runtime import security
from grasp_runtime.client import call_retry
from grasp_runtime.config import add_zenoh_args, config_from_args
from grasp_runtime.connect import FIRST_CONTACT_S, Unreachable, open_session
from grasp_runtime.presence import declare_client_token

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_NO_BUS = 0, 1, 2, 3


def _exit_code(err: BusError) -> int:
    return EXIT_NO_BUS if err.code in (ErrorCode.TIMEOUT, ErrorCode.NO_REPLY) else EXIT_FAILED


def cmd_reset(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """A new scene from a seed."""
    req = ResetRequest(
        seed=args.seed,
        gripper=args.gripper,
        distractors=args.distractors,
        caller=audit.who("reset"),
    )
    rep = call_retry(session, keys.SIM_RESET, req, SceneReply, timeout=args.timeout)
    return {
        "seed": rep.seed,
        "gripper": rep.gripper,
        "objects": rep.objects,
        "distractors": rep.distractors,
    }


def cmd_snapshot(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Save the current camera frame as a PNG, with detections and the angle drawn on it."""
    import cv2

    from grasp_operator.draw import annotate

    frame = call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=args.timeout)
    rgb = image_to_array(frame.image)
    dets, angle, notes = [], None, []
    try:
        dets, angle, notes = look(session, frame, timeout=args.timeout)
    except BusError as err:  # the frame alone is still worth saving
        notes.append(f"no detections: {err.message}")
    img = annotate(rgb, dets, angle) if not args.raw else rgb
    if not cv2.imwrite(args.out, cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise BusError(ErrorCode.FAILED, f"could not write {args.out}")
    return {
        "out": args.out,
        "seq": frame.seq,
        "scene_seed": frame.scene_seed,
        "detections": [
            {"label": d.label, "score": round(d.score, 3), "box": [round(v, 1) for v in d.box]}
            for d in dets
        ],
        "parallelepiped_angle_deg": None if angle is None else round(angle, 2),
        "notes": notes,
    }


def cmd_pick(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Ask the planner to pick an object; a failed pick raises with the planner's reason."""
    # the pick, and every motion it makes, is leased by this CLI's token: if the CLI goes
    # (Ctrl-C, killed, cut off), the arm stops (grasp_runtime.motion)
    token, owner = declare_client_token(session, "operator")
    req = GraspRequest(
        object=args.object,
        gripper=args.gripper,
        place_back=not args.no_place,
        refine=not args.no_refine,
        owner=owner,
    )
    try:
        res = call_retry(session, keys.PLANNER_GRASP, req, GraspResult, timeout=args.pick_timeout)
    finally:
        token.undeclare()
    out = result_dict(res)
    if not args.json:
        for st in res.stages:
            mark = "ok " if st.ok else "ERR"
            print(f"  [{mark}] {st.name:<9} {st.duration_s * 1000:7.0f} ms  {st.detail}")
    if not res.success:
        raise PickFailed(out)
    return out


class PickFailed(Exception):
    """A pick that ran but did not succeed (exit code 1, with the planner's reason)."""

    def __init__(self, result: dict) -> None:
        super().__init__(result["error"]["message"] if result["error"] else "pick failed")
        self.result = result


def _typed(build: Callable[..., object], *args: object, **values: object) -> object:
    """Typed options from the flags; a value they refuse is a usage error (exit 2)."""
    try:
        return build(*args, **values)
    except ValueError as err:
        raise UsageError(str(err)) from None


def _acquire_options(args: argparse.Namespace) -> AcquireOptions:
    return _typed(
        AcquireOptions,
        n=args.n,
        test=args.test,
        seed=args.seed,
        out=args.out,
        progress_bar=not args.no_progress,
        timeout=args.timeout,
    )


def _retrain_options(args: argparse.Namespace) -> RetrainOptions:
    return _typed(
        RetrainOptions,
        data=args.data,
        mix=args.mix,
        input=args.input,
        epochs=args.epochs,
        lr=args.lr,
        from_scratch=args.from_scratch,
        max_minutes=args.max_minutes,
        out=args.out,
        accept_mae=args.accept_mae,
        timeout=args.timeout,
    )


def _add_acquisition_parsers(sub: argparse._SubParsersAction) -> None:
    """``acquire`` and ``retrain-angle``: the paper's Acquisition loop."""
    a = sub.add_parser(
        "acquire", help="new angle dataset from the detector's crops in the live sim"
    )
    a.add_argument("--n", type=int, required=True, help="crops to collect")
    a.add_argument("--test", type=int, default=0, help="how many of them are held out (the last)")
    a.add_argument("--seed", type=int, default=50_000, help="first scene seed")
    a.add_argument("--out", default="out/acquired", help="dataset folder (default %(default)s)")
    a.add_argument("--no-progress", action="store_true")
    t = sub.add_parser(
        "retrain-angle",
        help="fine-tune the served angle network on acquired data; hot-reload it if no worse",
    )
    t.add_argument(
        "--data", action="append", required=True, help="acquired dataset folder (repeatable)"
    )
    t.add_argument(
        "--mix",
        action="append",
        default=[],
        help="also train on this dataset's train split, e.g. the original data/angle "
        "(repeatable; validation stays the acquired test crops)",
    )
    t.add_argument("--input", choices=["rgb", "binary"], default="rgb")
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument(
        "--lr", type=float, default=FINE_TUNE_LR, help="peak learning rate of the fine-tune"
    )
    t.add_argument(
        "--from-scratch",
        action="store_true",
        help="train a fresh network instead of fine-tuning the served one",
    )
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--out", default="out/angle-retrained", help="training run folder")
    t.add_argument(
        "--accept-mae",
        type=float,
        default=None,
        help="also require the validation MAE to be at most this many degrees "
        "(it must always be no worse than the served model's on the same crops)",
    )


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags and subcommands."""
    p = argparse.ArgumentParser(prog="grasp", description="zgrasp operator CLI")
    p.add_argument("--json", action="store_true", help="print results as one JSON object")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for each reply")
    p.add_argument(
        "-v", "--verbose", action="store_true", help="also print zenoh's own text on failures"
    )
    add_zenoh_args(p)
    sub = p.add_subparsers(dest="cmd", required=True)
    st = sub.add_parser(
        "status", help="each service alive, hung or absent; exit 1 if a needed one is not alive"
    )
    st.add_argument(
        "--need",
        default=None,
        help="comma-separated services that must be alive (default: " + ",".join(keys.NEEDED) + ")",
    )
    st.add_argument(
        "--health-timeout", type=float, default=2.0, help="seconds for each health answer"
    )
    r = sub.add_parser("reset", help="new scene from a seed")
    r.add_argument("--seed", type=int, required=True)
    r.add_argument("--gripper", choices=GRIPPER_NAMES, default=None)
    r.add_argument("--distractors", type=int, default=0)
    s = sub.add_parser("snapshot", help="save the current camera frame as a PNG")
    s.add_argument("out", help="output PNG path")
    s.add_argument("--raw", action="store_true", help="the frame only, nothing drawn")
    k = sub.add_parser("pick", help="pick up the named object")
    k.add_argument("object", choices=OBJECT_NAMES)
    k.add_argument(
        "--gripper",
        choices=GRIPPER_NAMES,
        default=None,
        help="tool to use; a different one than mounted rebuilds the scene from its seed",
    )
    k.add_argument("--no-place", action="store_true", help="keep holding the object afterwards")
    k.add_argument("--no-refine", action="store_true", help="skip the second look from above")
    k.add_argument("--pick-timeout", type=float, default=120.0, help="seconds for the whole pick")
    _add_acquisition_parsers(sub)
    for module in (bench, certs, console, record, replay, view, report, audit):
        module.add_parser(sub)
    for sp in sub.choices.values():  # `grasp pick toroid --json` works as well as `grasp --json`
        sp.add_argument(
            "--json", action="store_true", default=argparse.SUPPRESS, help="print JSON only"
        )
    return p


_CLOSE_WAIT = 1.0
_abandoned = threading.Event()  # a session close that did not finish in time


def _close(session: zenoh.Session) -> None:
    """Close the session, but never wait long for it.

    With a frozen router zenoh's close blocks for seconds (it is reconnecting), and the
    operator must hear the answer at once.
    """
    t = threading.Thread(target=session.close, daemon=True)
    t.start()
    t.join(_CLOSE_WAIT)
    if t.is_alive():
        _abandoned.set()


def main(argv: list[str] | None = None) -> int:
    """Run one CLI command; see the module docstring for exit codes.

    Without a bus (exit 3) or with a session close left behind, the process exits at once
    (os._exit) instead of waiting for zenoh's threads: call _main in-process instead.
    """
    code = _main(argv)
    if _abandoned.is_set() or code == EXIT_NO_BUS:  # now, rather than wait for zenoh's threads
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _open(args: argparse.Namespace) -> zenoh.Session | None:
    """The CLI's session, or None after saying why the router cannot be reached."""
    try:
        return open_session(config_from_args(args), args.connect_timeout)
    except Unreachable as err:
        hint = ""
        if security.secure_dir(args.secure):
            hint = (
                f" (secure mode as {args.identity or 'operator'}: is the router in secure "
                "mode, are its certificates and passwords from the same `grasp certs` run, "
                "and was this identity not rotated or revoked since?)"
            )
        print(f"grasp: cannot reach the zenoh router: {err.explain(args.verbose)}{hint}",
              file=sys.stderr)  # fmt: skip
        return None


def _console(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """``grasp console`` (the web server is imported only for it)."""
    from grasp_operator.console.server import serve

    return serve(session, args)


def _print_fields(result: dict) -> None:
    for k, v in result.items():
        print(f"{k}: {v}")


def _print_pick(result: dict) -> None:  # the stages were printed as they came
    print(
        f"picked the {result['object']} with the {result['gripper']}-finger gripper "
        f"in {result['cycle_s']:.2f} s"
    )


@dataclass(frozen=True)
class Command:
    """How the CLI runs one subcommand: its handler, with a session or without, and printer.

    Without a session the handler manages its own (bench may start a stack) or needs none.
    ``options`` turns the flags into a library function's typed options before the bus is
    touched (a bad value is a usage error at once); ``run`` then gets them instead of the
    flags.
    """

    run: Callable[..., dict]
    session: bool = True
    show: Callable[[dict], None] = _print_fields
    options: Callable[[argparse.Namespace], object] | None = None


COMMANDS: dict[str, Command] = {
    "status": Command(cmd_status, show=print_status),
    "reset": Command(cmd_reset),
    "snapshot": Command(cmd_snapshot),
    "pick": Command(cmd_pick, show=_print_pick),
    "acquire": Command(acquire, options=_acquire_options),
    "retrain-angle": Command(retrain, options=_retrain_options),
    "bench": Command(bench.run, session=False, options=lambda a: _typed(bench.options, a)),
    "certs": Command(certs.cmd_certs, session=False),
    "console": Command(_console),
    "record": Command(record.record),
    "replay": Command(replay.replay),
    "view": Command(view.view),
    "report": Command(report.report, session=False),
    "audit": Command(audit.audit, show=audit.show),
}


def _failed(args: argparse.Namespace, err: Exception) -> int:
    """Print a failed command's answer (JSON and/or words); its exit code."""
    if isinstance(err, UsageError):
        print(f"grasp {args.cmd}: {err}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(err, StatusFailed):
        if args.json:
            print(json.dumps({**err.result, "ok": False}))
        else:
            print_status(err.result)
        print(f"grasp status: {err}", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(err, PickFailed):
        if args.json:
            print(json.dumps({"ok": False, **err.result}))
        code = err.result["error"]["code"] if err.result["error"] else "failed"
        print(f"grasp pick: {err} [{code}]", file=sys.stderr)
        return EXIT_FAILED
    assert isinstance(err, BusError)
    if args.json:
        print(json.dumps({"ok": False, "error": {"code": str(err.code), "message": err.message}}))
    print(f"grasp {args.cmd}: {err.message} [{err.code}]", file=sys.stderr)
    return _exit_code(err)


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.connect_timeout is None:
        args.connect_timeout = FIRST_CONTACT_S
    command = COMMANDS[args.cmd]
    t0 = time.monotonic()
    try:
        opts = command.options(args) if command.options else args
    except UsageError as err:
        return _failed(args, err)
    session = None
    if command.session:
        session = _open(args)
        if session is None:
            return EXIT_NO_BUS
    try:
        result = command.run(session, opts) if command.session else command.run(opts)
    except (UsageError, StatusFailed, PickFailed, BusError) as err:
        return _failed(args, err)
    finally:
        if session is not None:
            _close(session)
    result["elapsed_s"] = round(time.monotonic() - t0, 3)
    if args.json:
        print(json.dumps({"ok": True, **result}))
    else:
        command.show(result)
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
