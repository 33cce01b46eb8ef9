r"""Benchmark grasp-detector: stream fps and query latency over the bus, in-process inference.

    python -m grasp_detector_train.bench --seconds 10 --json

Uses the stack at ``-e`` (default tcp/127.0.0.1:7447) when a router answers there; starts
whatever is missing (router on a free port, grasp-sim, grasp-detector) and stops what it
started, by pid. Frames: when this bench started the sim, it captures a few real frames,
stops the sim (so its renderer does not share the CPU) and replays them on
grasp/sim/v3/frame as fast as the detector takes them: the stream figure is then the
detector's throughput through the bus. With a sim it did not start, it measures that sim's
stream as it is. Stream latency is frame stamp -> detections received.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import threading
import time

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    CameraModel,
    CaptureRequest,
    DetectReply,
    DetectRequest,
    Frame,
    decode,
    encode,
)
from grasp_detector.detect import DEFAULT_TTA, add_verifier_arg
from grasp_ops.launch import Proc, start_router, start_service
from grasp_robotics.images import image_to_array
from grasp_runtime.client import alive_instances, call_retry
from grasp_runtime.config import DEFAULT_ENDPOINT, make_config
from grasp_runtime.report import print_report


def _router_up(endpoint: str) -> bool:
    host, _, port = endpoint.split("/", 1)[-1].rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return True
    except (OSError, ValueError):
        return False


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


def in_process(
    model: str,
    weights: str | None,
    images: list[np.ndarray],
    n: int,
    verifier: str | None = "default",
    tta: str = DEFAULT_TTA,
    cameras: list[CameraModel] | None = None,
) -> dict:
    """Median/p99 of detector.detect() in this process, at 1 and 2 torch threads.

    ``cameras``: each image's camera (its Frame's), for a metric verifier.
    """
    from grasp_detector.detect import make_detector

    det = make_detector(model, weights, verifier=verifier, tta=tta)
    out: dict = {"model": det.model_id, "iterations": n}
    threads = (1, 2) if model == "faster-rcnn" else (1,)
    for t in threads:
        if model == "faster-rcnn":
            import torch

            torch.set_num_threads(t)
        cams = cameras or [None] * len(images)
        for im, cam in zip(images[:3], cams[:3], strict=True):
            det.detect(im, camera=cam)
        ms = []
        for i in range(n):
            t0 = time.perf_counter()
            det.detect(images[i % len(images)], camera=cams[i % len(images)])
            ms.append((time.perf_counter() - t0) * 1000)
        out[f"threads_{t}"] = {"ms_p50": _pct(ms, 50), "ms_p99": _pct(ms, 99)}
    return out


def stream(session: zenoh.Session, frames: list[Frame] | None, seconds: float) -> dict:
    """Count detections published for streamed frames (replayed when ``frames`` is given)."""
    lat: list[float] = []
    seqs: list[int] = []
    lock = threading.Lock()

    def on_det(sample: zenoh.Sample) -> None:
        now = time.time()
        r = decode(sample.payload.to_bytes(), DetectReply)
        with lock:
            lat.append((now - r.stamp) * 1000)
            seqs.append(r.seq)

    sub = session.declare_subscriber(keys.DETECTOR_DETECTIONS, on_det)
    stop = threading.Event()
    published = [0]

    def replay() -> None:
        pub = session.declare_publisher(
            keys.SIM_FRAME, congestion_control=zenoh.CongestionControl.DROP
        )
        seq = 10_000_000
        while not stop.is_set():
            f = frames[seq % len(frames)]
            f.seq, f.stamp = seq, time.time()
            f.image.stamp = f.stamp
            pub.put(encode(f))
            published[0] += 1
            seq += 1
            time.sleep(0.008)  # ~120 Hz offered: more than the detector can take
        pub.undeclare()

    player = threading.Thread(target=replay, daemon=True) if frames else None
    if player:
        player.start()
    time.sleep(1.0)  # warm-up, discarded
    with lock:
        lat.clear()
        seqs.clear()
    p0 = published[0]
    t0 = time.monotonic()
    time.sleep(seconds)
    with lock:
        n, elapsed, la = len(lat), time.monotonic() - t0, list(lat)
    offered = published[0] - p0
    stop.set()
    if player:
        player.join(timeout=2)
    sub.undeclare()
    return {
        "source": "replay" if frames else "sim",
        "fps": round(n / elapsed, 1),
        "detections_messages": n,
        "frames_offered": offered if frames else None,
        "latency_ms_p50": _pct(la, 50),
        "latency_ms_p99": _pct(la, 99),
    }


def queries(session: zenoh.Session, frame: Frame, seconds: float) -> dict:
    """Sequential detect queries with one frame: round-trip latency and throughput."""
    req = DetectRequest.for_frame(frame)
    req.seq = 1
    r = call_retry(session, keys.DETECTOR_DETECT, req, DetectReply, timeout=10.0)  # warm-up
    rtt, inf = [], []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        t = time.perf_counter()
        r = call_retry(session, keys.DETECTOR_DETECT, req, DetectReply, timeout=5.0)
        rtt.append((time.perf_counter() - t) * 1000)
        inf.append(r.inference_ms)
    elapsed = time.monotonic() - t0
    return {
        "queries": len(rtt),
        "qps": round(len(rtt) / elapsed, 1),
        "latency_ms_p50": _pct(rtt, 50),
        "latency_ms_p99": _pct(rtt, 99),
        "service_inference_ms_p50": _pct(inf, 50),
        "model": r.model,
    }


def _frames(s, endpoint: str, tmp: str, secure, started: list, names: list[str]) -> list[Frame]:
    """One frame from a running sim, or four scenes from a sim this bench starts and stops."""
    own_sim = not alive_instances(s, "sim")
    if own_sim:
        sim = start_service(
            "grasp_sim.main", endpoint, "sim", ["--rate", "0", "--pace", "fast"], tmp, secure=secure
        )
        started.append(("sim", sim))
    frames = [call_retry(s, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10.0)]
    if own_sim:  # more scenes to replay, then free the CPU the renderer takes
        from grasp_bus.messages import ResetRequest, SceneReply

        for seed in (11, 12, 13):
            call_retry(s, keys.SIM_RESET, ResetRequest(seed=seed), SceneReply)
            frames.append(call_retry(s, keys.SIM_CAPTURE, CaptureRequest(), Frame))
        started.pop()[1].stop()
        names.append("sim (captured frames, then stopped)")
    return frames


def main(argv: list[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.bench", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--seconds", type=float, default=10.0, help="per measurement")
    p.add_argument("-e", "--connect", default=DEFAULT_ENDPOINT, help="stack to measure")
    p.add_argument("--model", choices=["faster-rcnn", "classic"], default="faster-rcnn")
    p.add_argument("--weights", default=None)
    add_verifier_arg(p)
    p.add_argument("--detector-threads", type=int, default=1, help="for a detector it starts")
    p.add_argument("--iterations", type=int, default=200, help="in-process inference runs")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--secure",
        default=None,
        metavar="DIR",
        help="measure on a secure bus (TLS, mTLS, access control; files of `grasp certs`)",
    )
    args = p.parse_args(argv)
    if args.secure and args.connect == DEFAULT_ENDPOINT:
        args.connect = "tls/localhost:7447"

    started: list[tuple[str, Proc]] = []
    names: list[str] = []
    endpoint = args.connect
    tmp = tempfile.mkdtemp(prefix="grasp-det-bench-")
    out: dict = {}
    try:
        if not _router_up(endpoint):
            endpoint, proc = start_router(secure=args.secure)
            started.append(("router", proc))
            names.append("router")
        conf = make_config(connect=[endpoint], connect_timeout=10, secure=args.secure)
        with zenoh.open(conf) as s:
            frames = _frames(s, endpoint, tmp, args.secure, started, names)
            own_sim = len(frames) > 1
            images = [image_to_array(f.image).copy() for f in frames]
            cams = [f.camera for f in frames]
            out["in_process"] = in_process(
                args.model,
                args.weights,
                images,
                args.iterations,
                args.verifier,
                args.tta,
                cams,
            )
            if not alive_instances(s, "detector"):
                extra = ["--model", args.model, "--threads", str(args.detector_threads), "--stream"]
                if args.weights:
                    extra += ["--weights", args.weights]
                extra += ["--verifier", args.verifier, "--tta", args.tta]
                proc = start_service(
                    "grasp_detector.main", endpoint, "detector", extra, tmp, secure=args.secure
                )
                started.append(("detector", proc))
                names.append("detector")
            out["stream"] = stream(s, frames if own_sim else None, args.seconds)
            out["query"] = queries(s, frames[0], args.seconds)
        out["endpoint"] = endpoint
        out["secure"] = bool(args.secure)
        out["started"] = names
    finally:
        for _, proc in reversed(started):
            proc.stop()
    print_report(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
