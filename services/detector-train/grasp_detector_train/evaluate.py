r"""Evaluate a detector on a fresh sim test set: classification, COCO AP, false positives.

    python -m grasp_detector_train.evaluate --weights W --n 200 --seed 1000 --json
    python -m grasp_detector_train.evaluate --model classic --n 200 --seed 1000 --json

Generates ``--n`` scenes with grasp_sim (seed S, the sim's usual 30 % distractor scenes) or
reads ``--data DIR`` (its test split), plus ``--distractor-n`` scenes that all hold unknown
distractor objects (seed S+1). Prints one JSON object; writes the confusion matrix (the
paper's figure 4) and example detections (figure 5) as PNGs under ``--out``.

This is the command; the protocol (matching, ignore regions for objects the frame cuts by
more than half, false positives on unknown objects) is grasp_detector_train.metrics, the figures
grasp_detector_train.figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from grasp_detector.detect import (
    DEFAULT_SCORE_THRESHOLD,
    MODELS,
    Detector,
    add_verifier_arg,
    make_detector,
)
from grasp_detector_train.figures import write_figures
from grasp_detector_train.hardcases import case_figure, case_metrics, recall_by_truncation
from grasp_detector_train.metrics import (
    TRUNCATION_IGNORE,
    cameras,
    metrics_on_distractors,
    metrics_on_test_set,
    run_detector,
)
from grasp_runtime.report import print_report

log = logging.getLogger("grasp-detector.evaluate")


class OtherSetError(ValueError):
    """A ``--sets`` folder holds a different test set than the one asked for."""


def generate(n: int, seed: int, out: Path, distractor_p: float, hard: str | None = None) -> Path:
    """A fresh test set from the sim (all ``n`` images in test.json); every one ``hard`` if given.

    A folder that already holds this very set (``--sets``) is reused as it is, so a second
    detector or verifier is scored on the same images without rendering them again (2,900
    images take about 9 min); one that holds another set is refused (OtherSetError).
    """
    if (out / "summary.json").is_file():
        _check_same_set(out, n, seed, distractor_p, hard)
        return out
    os.environ.setdefault("MUJOCO_GL", "egl")
    from grasp_sim.dataset import make_detection

    extra = {"hard_p": 1.0, "hard_cases": (hard,)} if hard else {}
    make_detection(n, n, seed, out, distractor_p=distractor_p, progress=False, **extra)
    return out


def _check_same_set(out: Path, n: int, seed: int, distractor_p: float, hard: str | None) -> None:
    """Raise OtherSetError unless ``out``'s summary.json describes the set generate() would make."""
    got = json.loads((out / "summary.json").read_text())
    cases = {k: v for k, v in got.get("hard_cases", {}).items() if v}
    want = {"test": n, "train": 0, "seed": seed, "distractor_p": distractor_p}
    diff = [f"{k} {got.get(k)} (wanted {v})" for k, v in want.items() if got.get(k) != v]
    if cases != ({hard: n} if hard else {}):
        diff.append(f"hard cases {cases or 'none'} (wanted {hard or 'none'})")
    if diff:
        raise OtherSetError(
            f"{out} holds another set: {', '.join(diff)}; remove it or name another --sets folder"
        )


def hard_case_seed(seed: int, k: int) -> int:
    """The sim seed of hard case number ``k`` (HARD_CASES order) for an evaluation at ``seed``."""
    return seed + 10 + k


def evaluate_hard_cases(
    detector: Detector, n: int, seed: int, tmp: Path, threshold: float, out_dir: Path | None
) -> dict:
    """``n`` scenes of each hard case (grasp_sim.hard), each case's metrics and figure."""
    from grasp_detector_train.engine import load_split
    from grasp_sim.hard import HARD_CASES

    res = {}
    for k, case in enumerate(HARD_CASES):
        s = hard_case_seed(seed, k)
        data = load_split(generate(n, s, tmp / f"hard_{case}", 0.3, case), "test")
        preds, _ = run_detector(detector, data.images, cameras(data))
        m = case_metrics(data, preds, threshold) | {"seed": s}
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            path = out_dir / f"hard_{case}.png"
            m["figure"] = case_figure(data, preds, m, path, case, detector.model_id, threshold)
        res[case] = m
    return res


def evaluate_detector(
    detector: Detector,
    data,
    distractor_data,
    threshold: float,
    out_dir: Path | None,
    name: str = "",
    truncation_ignore: float | None = TRUNCATION_IGNORE,
) -> dict:
    """Every metric of one detector on a test set and a distractor set (and the figures)."""
    preds, ms = run_detector(detector, data.images, cameras(data))
    headline, detail = metrics_on_test_set(data, preds, threshold, truncation_ignore)
    res: dict = dict(headline)
    dpreds = None
    if distractor_data is not None:
        dpreds, _ = run_detector(detector, distractor_data.images, cameras(distractor_data))
        res |= metrics_on_distractors(distractor_data, dpreds, threshold, truncation_ignore)
    res |= {"model": detector.model_id, "score_threshold": threshold}
    res["recall_by_truncation"] = recall_by_truncation(data, preds, threshold)
    res |= detail
    res["inference_ms_p50"] = round(float(np.median(ms)), 2)
    if out_dir is not None:
        res["figures"] = write_figures(
            out_dir,
            name,
            detector.model_id,
            np.asarray(res["confusion_matrix"]),
            res["ignored_truncated_objects"],
            data,
            preds,
            distractor_data,
            dpreds,
            threshold,
            truncation_ignore,
        )
    return res


def get_args_parser() -> argparse.ArgumentParser:
    """Evaluation flags."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.evaluate", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--model", choices=MODELS, default="faster-rcnn")
    p.add_argument("--weights", default=None, help="checkpoint (default: the shipped one)")
    add_verifier_arg(p)
    p.add_argument("--n", type=int, default=200, help="test images to generate")
    p.add_argument("--seed", type=int, default=1000, help="sim seed of the test set (fresh!)")
    p.add_argument("--data", type=Path, default=None, help="use DIR/test.json instead")
    p.add_argument(
        "--distractor-n",
        type=int,
        default=100,
        help="scenes that all hold distractors (seed S+1), for false positives; 0 = skip",
    )
    p.add_argument(
        "--hard-n",
        type=int,
        default=100,
        help="scenes of each hard case (grasp_sim.hard; case k at seed S+10+k); 0 = skip",
    )
    p.add_argument("--score-threshold", type=float, default=DEFAULT_SCORE_THRESHOLD)
    p.add_argument(
        "--truncation-ignore",
        type=float,
        default=TRUNCATION_IGNORE,
        help="objects cut by the frame more than this are ignore regions; 1 = count all",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=Path, default=Path("out/detector/eval"), help="figures here")
    p.add_argument(
        "--sets",
        type=Path,
        default=None,
        help="keep the generated test sets under this folder and reuse them when they are "
        "the same sets (to score another detector or verifier on the same images)",
    )
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    return p


def _evaluate_all(args: argparse.Namespace, detector: Detector, root: Path) -> dict:
    """Generate (or reuse, under ``root``) the test sets and evaluate ``detector`` on them."""
    from grasp_detector_train.engine import load_split

    if args.data is not None:
        data = load_split(args.data, "test")
    else:
        data = load_split(generate(args.n, args.seed, root / "test", 0.3), "test")
    distractors = None
    if args.distractor_n > 0:
        droot = generate(args.distractor_n, args.seed + 1, root / "distractors", 1.0)
        distractors = load_split(droot, "test")
    res = evaluate_detector(
        detector,
        data,
        distractors,
        args.score_threshold,
        args.out,
        args.model,
        None if args.truncation_ignore >= 1 else args.truncation_ignore,
    )
    if args.hard_n > 0:
        res["hard_cases"] = evaluate_hard_cases(
            detector, args.hard_n, args.seed, root, args.score_threshold, args.out
        )
    return res


def main(argv: list[str] | None = None) -> int:
    """Generate (or load) the test sets, evaluate, print JSON, write the figures."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="WARNING" if args.json else "INFO")
    if args.model == "faster-rcnn":
        import torch

        torch.set_num_threads(args.threads)
    detector = make_detector(
        args.model, args.weights, args.score_threshold, args.verifier, args.tta
    )
    try:
        with tempfile.TemporaryDirectory(prefix="grasp-det-eval-") as tmp:
            res = _evaluate_all(args, detector, args.sets or Path(tmp))
    except OtherSetError as err:
        print(f"grasp_detector_train.evaluate: {err}", file=sys.stderr)
        return 2
    res["seed"] = None if args.data is not None else args.seed
    res["data"] = str(args.data) if args.data is not None else f"sim seed {args.seed}"
    print_report(res, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
