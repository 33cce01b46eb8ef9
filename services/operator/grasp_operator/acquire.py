"""The paper's Acquisition: an angle dataset from the detector's crops in the live sim.

``retrain`` then fine-tunes the served angle network on it and hot-reloads the angle service
when the result is no worse than the served model on the same held-out crops.

Each sample is a fresh seeded scene seen from the observation pose: the frame and the
detector's box of the parallelepiped go to the angle service, which cuts the crop itself
(``want_crop``), and the crop it returns is stored (with its binarised form), so the dataset
holds exactly what the network read; the label is the true angle from the sim
(grasp/sim/v3/truth). The folder has the layout of ``python -m grasp_sim.dataset angle``
(rgb/, binary/, labels.json), so the same training command reads either.

The library functions take typed options (AcquireOptions, RetrainOptions): the CLI and the
console are two front ends over them. The new weights travel to the angle service as bytes
(ReloadRequest.checkpoint), so retraining works wherever each runs (no shared disk).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    INPUTS,
    SCORE_THRESHOLD,
    AngleReply,
    AngleRequest,
    CaptureRequest,
    DetectReply,
    DetectRequest,
    Frame,
    ReloadReply,
    ReloadRequest,
    ResetRequest,
    SceneReply,
    TruthReply,
    WeightsReply,
    WeightsRequest,
)
from grasp_operator.audit import who
from grasp_robotics.crops import binarize, image_angle_deg
from grasp_robotics.images import image_to_array
from grasp_runtime.client import alive_instances, call, call_retry

# Peak learning rate of retrain-angle's fine-tune. The served model is already within about
# 0.3 deg on acquired crops, and 5e-4 (the first default) moved it away: on 300 fresh crops
# (seeds 410000 and 420000) 30 epochs gave 0.331 / 0.400 deg against the served 0.321 / 0.377
# and were refused; 1e-4 gave 0.320 / 0.377, no worse (the angle model card).
FINE_TUNE_LR = 1e-4


@dataclass
class AcquireOptions:
    """What ``acquire`` collects: ``n`` crops from scene seeds ``seed``, ``seed + 1``, ...

    The last ``test`` crops are held out (split "test"); ``out`` is the dataset folder.
    """

    n: int
    test: int = 0
    seed: int = 50_000
    out: str = "out/acquired"
    progress_bar: bool = False
    timeout: float = 10.0

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"acquire: n must be at least 1, got {self.n}")
        if not 0 <= self.test <= self.n:
            raise ValueError(f"acquire: test must lie in [0, n={self.n}], got {self.test}")
        if self.timeout <= 0:
            raise ValueError(f"acquire: timeout must be positive, got {self.timeout}")


@dataclass
class RetrainOptions:
    """How ``retrain`` fine-tunes (or trains from scratch) and when it accepts the result.

    ``data``: acquired dataset folders (train and held-out crops); ``mix``: further datasets
    whose train split is added; ``accept_mae``: an extra cap in degrees on the held-out MAE.
    """

    data: list[str]
    mix: list[str] = field(default_factory=list)
    input: str = "rgb"
    epochs: int = 30
    lr: float = FINE_TUNE_LR
    from_scratch: bool = False
    max_minutes: float | None = None
    out: str = "out/angle-retrained"
    accept_mae: float | None = None
    timeout: float = 10.0

    def __post_init__(self) -> None:
        if not self.data:
            raise ValueError("retrain: data needs at least one acquired dataset folder")
        if self.input not in INPUTS:
            raise ValueError(f"retrain: input {self.input!r} not one of {', '.join(INPUTS)}")
        if self.epochs < 1:
            raise ValueError(f"retrain: epochs must be at least 1, got {self.epochs}")
        if not self.lr > 0:
            raise ValueError(f"retrain: lr must be positive, got {self.lr}")
        if self.timeout <= 0:
            raise ValueError(f"retrain: timeout must be positive, got {self.timeout}")


def _served_crop(
    session: zenoh.Session, frame: Frame, box: list[float], timeout: float
) -> np.ndarray:
    """The crop grasp-angle cuts from ``frame`` for ``box``: exactly what its network reads."""
    rep = call_retry(
        session,
        keys.ANGLE_ESTIMATE,
        AngleRequest(image=frame.image, box=box, want_crop=True),
        AngleReply,
        timeout=timeout,
    )
    if rep.crop is None:
        raise BusError(
            ErrorCode.FAILED, f"grasp-angle ({rep.model}) returned no crop for want_crop"
        )
    return image_to_array(rep.crop)


def _save_crop(
    out: Path, i: int, frame: Frame, crop: np.ndarray, box: list[float], yaw: float, seed: int,
    test: bool,
) -> dict:  # fmt: skip
    """Write crop ``i`` (rgb and binary) and return its label row, angle from ground truth."""
    rot = np.asarray(frame.camera.rotation).reshape(3, 3)
    angle = image_angle_deg(np.array([math.cos(yaw), math.sin(yaw), 0.0]), rot)
    name = f"{i:05d}.png"
    cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(out / "binary" / name), binarize(crop))
    return {
        "file": name,
        "angle_deg": round(angle, 4),
        "scene_seed": seed,
        "split": "test" if test else "train",
        "box": [round(v, 1) for v in box],
    }


def acquire(
    session: zenoh.Session,
    args: AcquireOptions,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Collect ``args.n`` detector crops of the parallelepiped with true angles.

    ``on_progress(done, total)`` is called after every crop (the console's progress bar).
    """
    from tqdm import tqdm

    out = Path(args.out)
    for sub in ("rgb", "binary"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    rows, missed, scenes = [], 0, 0
    model = ""
    t0 = time.monotonic()
    bar = tqdm(total=args.n, desc="acquire", unit="crop", disable=not args.progress_bar)
    while len(rows) < args.n:
        if scenes >= 3 * args.n + 20:
            raise BusError(
                ErrorCode.FAILED,
                f"only {len(rows)} crops after {scenes} scenes: "
                "the detector does not find the parallelepiped",
            )
        seed = args.seed + scenes
        scenes += 1
        call_retry(
            session, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply, timeout=args.timeout
        )
        frame = call_retry(session, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=args.timeout)
        det = call_retry(
            session,
            keys.DETECTOR_DETECT,
            DetectRequest.for_frame(frame),
            DetectReply,
            timeout=args.timeout,
        )
        model = det.model
        boxes = [
            d for d in det.detections if d.label == "parallelepiped" and d.score >= SCORE_THRESHOLD
        ]
        if not boxes:
            missed += 1
            continue
        box = max(boxes, key=lambda d: d.score).box
        truth = call_retry(session, keys.SIM_TRUTH, None, TruthReply, timeout=args.timeout)
        obj = next(o for o in truth.objects if o.name == "parallelepiped")
        crop = _served_crop(session, frame, box, args.timeout)
        i = len(rows)
        rows.append(_save_crop(out, i, frame, crop, box, obj.yaw, seed, i >= args.n - args.test))
        bar.update(1)
        if on_progress:
            on_progress(len(rows), args.n)
    bar.close()
    labels = {
        "seed": args.seed,
        "size": 50,
        "source": "acquisition",
        "detector": model,
        "crops": rows,
    }
    (out / "labels.json").write_text(json.dumps(labels))
    return {
        "out": str(out),
        "crops": len(rows),
        "test": args.test,
        "scenes": scenes,
        "missed": missed,
        "detector": model,
        "seconds": round(time.monotonic() - t0, 1),
    }


def _train(
    cmd: list[str], run: Path, epochs: int, on_progress: Callable[[int, int], None] | None
) -> subprocess.CompletedProcess:
    """Run the training command; report the epochs it has logged every half second."""
    log_path = run / "log.jsonl"
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=os.environ.copy()) as p:
        out: list[str] = []
        reader = threading.Thread(target=lambda: out.extend(p.stdout), daemon=True)
        reader.start()
        while p.poll() is None:
            time.sleep(0.5)
            if on_progress and log_path.is_file():
                on_progress(min(epochs, len(log_path.read_text().splitlines())), epochs)
        reader.join(timeout=5)
    return subprocess.CompletedProcess(cmd, p.returncode, "".join(out), None)


def served_weights(session: zenoh.Session, kind: str, path: Path, timeout: float) -> str:
    """Fetch the checkpoint grasp-angle serves for ``kind`` into ``path``; its model id."""
    rep = call(session, keys.ANGLE_WEIGHTS, WeightsRequest(input=kind), WeightsReply, timeout)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(rep.checkpoint)
    return rep.model


def _train_command(args: RetrainOptions, run: Path, weights: Path, served: Path) -> list[str]:
    """The grasp_angle.train command line: fine-tune (or from scratch), scored on acquired crops.

    The validation crops are the acquired test crops only, and the served model is scored on
    the same crops (``--baseline``).
    """
    cmd = [sys.executable, "-m", "grasp_angle.train", "--input", args.input]
    cmd += ["--epochs", str(args.epochs), "--out", str(run), "--export", str(weights)]
    cmd += ["--baseline", str(served)]
    if not args.from_scratch:
        cmd += ["--init", str(served), "--lr", str(args.lr), "--keep", "last"]
    for d in [*args.data, *args.mix]:
        cmd += ["--data", str(d)]
    for d in args.data:  # the held-out crops are the acquired ones, whatever is mixed in
        cmd += ["--val", str(d)]
    if args.max_minutes:
        cmd += ["--max-minutes", str(args.max_minutes)]
    return cmd


def retrain(
    session: zenoh.Session,
    args: RetrainOptions,
    on_progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Fine-tune the served angle network on acquired crops; hot-reload it if it is no worse.

    The served checkpoint comes over the bus (grasp/angle/v3/weights). Training starts from
    it (``--from-scratch`` trains a fresh network instead), optionally with other datasets
    mixed in (``--mix``), and keeps its last epoch. The result is accepted only if its MAE on
    the acquired test crops is at most the served model's on the same crops (and at most
    ``--accept-mae`` when given); the reply gives both figures either way.
    ``on_progress(epochs_done, epochs)`` follows the run's log.jsonl while it trains.
    """
    run = Path(args.out).resolve()
    weights = run / f"retrained_{args.input}.pt"
    served = run / f"served_{args.input}.pt"
    served_id = served_weights(session, args.input, served, args.timeout)
    cmd = _train_command(args, run, weights, served)
    t0 = time.monotonic()
    proc = _train(cmd, run, args.epochs, on_progress)
    if proc.returncode != 0:
        raise BusError(
            ErrorCode.FAILED, f"training failed (exit {proc.returncode}): {' '.join(cmd)}"
        )
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith("{")]
    metrics = json.loads(lines[-1]) if lines else {}
    mae = metrics.get("val", {}).get("mae_deg")
    base = metrics.get("baseline_val", {}).get("mae_deg")
    n = metrics.get("val", {}).get("n")
    figures = (
        f"{mae} deg against the served {served_id}'s {base} deg on the same {n} held-out crops"
    )
    cap = args.accept_mae
    if mae is None or base is None or mae > base or (cap is not None and mae > cap):
        why = f" and above --accept-mae {cap}" if cap is not None and mae and mae > cap else ""
        raise BusError(
            ErrorCode.FAILED,
            f"not reloaded: the retrained model's validation MAE is {figures}{why}; "
            f"still serving {served_id} (new weights kept at {weights})",
        )
    reloaded = reload_everywhere(session, weights, args.input, args.timeout)
    rep = next(iter(reloaded.values()))
    return {
        "instances": {i: r.model for i, r in reloaded.items()},
        "weights": str(weights),
        "sha256": rep.sha256,
        "train_seconds": round(time.monotonic() - t0, 1),
        "mode": "from scratch" if args.from_scratch else "fine-tuned",
        "val_mae_deg": mae,
        "served_val_mae_deg": base,
        "held_out_crops": n,
        "accepted": f"retrained MAE {figures}",
        "metrics": metrics,
        "model": rep.model,
        "previous": rep.previous,
        "input": rep.input,
    }


def reload_everywhere(
    session: zenoh.Session, weights: Path, kind: str, timeout: float
) -> dict[str, ReloadReply]:
    """Send the checkpoint's bytes to every live grasp-angle replica; check each one's hash.

    The bytes travel in the request (no shared disk), and each replica answers with the
    SHA-256 of what it now serves, which must be this file's.
    """
    data = weights.read_bytes()
    local = hashlib.sha256(data).hexdigest()
    # every replica serves the new weights, not just the one a plain call would reach
    insts = [keys.instance_of(k) for k in alive_instances(session, "angle", timeout=2.0)]
    if not insts:
        raise BusError(ErrorCode.NO_REPLY, "no grasp-angle is on the bus to reload")
    req = ReloadRequest(checkpoint=data, input=kind, caller=who("retrain-angle"))
    req.validate()  # an oversized checkpoint is refused here, with its size, not by the router
    out = {}
    for i in insts:
        rep = call(session, keys.instance_key("angle", i, "reload"), req, ReloadReply, timeout)
        if rep.sha256 != local:
            raise BusError(
                ErrorCode.FAILED,
                f"grasp-angle {i} reports serving sha256 {rep.sha256 or '(none)'}, "
                f"but {weights} has {local}",
            )
        out[i] = rep
    return out
