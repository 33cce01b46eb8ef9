"""Evaluate an angle model (or the minAreaRect baseline) on fresh sim crops.

    python -m grasp_angle.evaluate --input rgb --n 200 --seed 1000 --json
    python -m grasp_angle.evaluate --input all --n 200 --seed 1000 --plot out/angle_boxplot.png --json

Crops come from grasp_sim.dataset.make_angle: seeded scenes, the parallelepiped's ground-truth
box, grasp_robotics.crops.square_crop (the code the live system runs on detector boxes) and
binarize for the binary and classic inputs. Use seeds never used for training (>= 1000).
Errors are folded on the 180-degree circle; outliers are beyond 1.5 IQR of the signed error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from grasp_angle.baseline import classic_angle
from grasp_angle.engine import error_stats, load_crops
from grasp_angle.model import DEFAULT_WEIGHTS, CheckpointError, load_checkpoint
from grasp_angle.presets import DEFAULT_TTA, TTA_MODES, predict, to_input
from grasp_robotics.crops import angle_error_deg

KINDS = ("rgb", "binary", "classic")
LABELS = {"rgb": "RGB CNN", "binary": "binary CNN", "classic": "minAreaRect"}


def eval_crops(
    n: int, seed: int, data: Path | None = None, progress: bool = False
) -> tuple[np.ndarray, np.ndarray, int]:
    """(RGB crops, labels, seed) of ``n`` held-out crops: from ``data`` or made now by the sim.

    A ``data`` folder without labels.json is filled (a cache for repeated runs).
    """
    if data is not None and (data / "labels.json").exists():
        got_seed = json.loads((data / "labels.json").read_text())["seed"]
        if got_seed != seed:
            raise ValueError(f"{data} holds crops of seed {got_seed}, not {seed}")
        crops, labels = load_crops([data], "test")
        if len(crops) < n:
            raise ValueError(f"{data} holds {len(crops)} test crops, fewer than --n {n}")
        return crops[:n], labels[:n], seed
    os.environ.setdefault("MUJOCO_GL", "egl")
    from grasp_sim.dataset import make_angle

    with tempfile.TemporaryDirectory(prefix="grasp-angle-eval-") as tmp:
        out = data or Path(tmp)
        make_angle(n, test=n, seed=seed, out=out, progress=progress)
        crops, labels = load_crops([out], "test")
    return crops, labels, seed


def run_kind(kind: str, crops: np.ndarray, weights: str | None, tta: str) -> tuple[np.ndarray, str]:
    """Predictions of one input kind on RGB crops, and the model's name."""
    if kind == "classic":
        return np.array([classic_angle(to_input(c, "binary")) for c in crops]), "cv2.minAreaRect"
    m = load_checkpoint(weights or DEFAULT_WEIGHTS[kind], expect_input=kind)
    x = np.stack([to_input(c, kind) for c in crops])
    return predict(m.net, x, tta=tta), m.model_id


def boxplot(errors: dict[str, np.ndarray], path: Path, title: str, zoom: float = 12.0) -> None:
    """The paper's figure 6: signed errors of each method side by side, full range and zoomed.

    The zoomed panel (+-``zoom`` degrees, the paper's scale) counts the points it cuts off.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in KINDS if k in errors]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), dpi=120)
    for ax, lim in zip(axes, (None, zoom), strict=True):
        ax.boxplot([errors[k] for k in kinds], whis=1.5, widths=0.5)
        names = []
        for k in kinds:
            name = f"{LABELS[k]}\nMAE {np.abs(errors[k]).mean():.2f} deg"
            cut = int((np.abs(errors[k]) > lim).sum()) if lim else 0
            names.append(name + (f"\n{cut} beyond +-{lim:g}" if cut else ""))
        ax.set_xticks(range(1, len(kinds) + 1), names)
        ax.axhline(0, color="0.7", lw=0.8, zorder=0)
        ax.grid(axis="y", alpha=0.3)
        if lim:
            ax.set_ylim(-lim, lim)
            ax.set_title(f"zoom: +-{lim:g} deg")
        else:
            ax.set_title("full range")
    axes[0].set_ylabel("signed angle error (deg, folded on 180)")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Print the metrics as JSON (or text); optionally write the boxplot of all three."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_angle.evaluate", description=__doc__.split("\n\n")[0]
    )
    p.add_argument(
        "--input",
        choices=[*KINDS, "all"],
        default="rgb",
        help="model input, classic = minAreaRect baseline, all = the three",
    )
    p.add_argument("--baseline", action="store_true", help="same as --input classic")
    p.add_argument(
        "--weights", default=None, help="checkpoint for --input rgb|binary (default: shipped)"
    )
    p.add_argument("--weights-rgb", default=None, help="RGB checkpoint for --input all / --plot")
    p.add_argument(
        "--weights-binary", default=None, help="binary checkpoint for --input all / --plot"
    )
    p.add_argument("--n", type=int, default=200)
    p.add_argument(
        "--seed", type=int, default=1000, help="scene seed of the crops (not a training seed)"
    )
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="folder of held-out crops to use, or to fill (cache) if it has no labels.json",
    )
    p.add_argument("--tta", choices=list(TTA_MODES), default=DEFAULT_TTA)
    p.add_argument(
        "--plot", type=Path, default=None, help="write the boxplot PNG (rgb, binary, classic)"
    )
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    kind = "classic" if args.baseline else args.input
    if args.weights and kind not in ("rgb", "binary"):
        p.error("--weights needs --input rgb or binary (use --weights-rgb/--weights-binary)")
    import torch

    torch.set_num_threads(args.threads)
    try:
        crops, labels, seed = eval_crops(args.n, args.seed, args.data, progress=not args.json)
    except ValueError as err:
        p.error(str(err))
    weights = {"rgb": args.weights_rgb, "binary": args.weights_binary}
    if args.weights:
        weights[kind] = args.weights
    kinds = list(KINDS) if kind == "all" or args.plot else [kind]
    results, errors = {}, {}
    for k in kinds:
        try:
            pred, model = run_kind(k, crops, weights.get(k), args.tta)
        except CheckpointError as err:
            p.error(str(err))
        errors[k] = angle_error_deg(pred, labels)
        results[k] = {
            **error_stats(pred, labels),
            "input": k,
            "model": model,
            "seed": seed,
            "tta": args.tta if k != "classic" else None,
        }
    if args.plot:
        boxplot(errors, args.plot, f"{len(labels)} held-out sim crops, seed {seed}")
    out = results if kind == "all" else results[kind]
    if args.json:
        print(json.dumps(out))
    else:
        for k, r in results.items() if kind == "all" else [(kind, out)]:
            print(f"{k}: " + ", ".join(f"{a}={b}" for a, b in r.items()), file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
