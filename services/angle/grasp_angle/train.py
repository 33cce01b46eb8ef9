r"""Train the angle CNN on grasp_sim angle crops (RGB or binary input).

    python -m grasp_angle.train --input rgb --data data/angle --data data/angle_s1 \
        --epochs 60 --out runs/angle_rgb --export services/angle/grasp_angle/weights/angle_rgb.pt

Validation uses the ``test`` split of the --data folders (or of --val; never trained on).
``--init W`` fine-tunes from a servable checkpoint instead of training from scratch, and
``--baseline W`` scores another checkpoint on the same validation crops. The run folder
gets last.pt (full state, for --resume), best.pt (servable, best validation MAE) and
log.jsonl; --export copies best.pt where the service loads it from.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from grasp_angle.engine import NonFiniteLoss, error_stats, load_crops, train_one_epoch
from grasp_angle.model import (
    INPUTS,
    AngleNet,
    in_channels,
    load_checkpoint,
    make_model_id,
    save_checkpoint,
)
from grasp_angle.presets import TTA_MODES, TrainAugment, predict, to_input

log = logging.getLogger("grasp-angle.train")


def get_args_parser() -> argparse.ArgumentParser:
    """Training flags; the defaults are the recipe of the shipped weights."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_angle.train", description=__doc__.split("\n\n")[0]
    )
    p.add_argument(
        "--input", choices=INPUTS, default="rgb", help="network input: RGB crop or binary mask"
    )
    p.add_argument(
        "--data",
        action="append",
        type=Path,
        default=None,
        help="grasp_sim.dataset angle folder (repeatable; default data/angle)",
    )
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--batch-size", type=int, default=100, help="the paper's batch size")
    p.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (AdamW, one-cycle)")
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument(
        "--p-rotate",
        type=float,
        default=0.5,
        help="probability of a free rotation on top of the exact dihedral flips",
    )
    p.add_argument(
        "--no-color", action="store_true", help="no colour jitter / channel shuffle (rgb)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (1: on shared cores 2 threads ran ~9x slower)",
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop after the epoch that passes this wall-clock budget",
    )
    p.add_argument(
        "--tta",
        choices=list(TTA_MODES),
        default="dihedral",
        help="test-time augmentation for the final validation (the eval preset)",
    )
    p.add_argument(
        "--val",
        action="append",
        type=Path,
        default=None,
        help="validate on the test split of these folders only (default: every --data)",
    )
    p.add_argument(
        "--init", type=Path, default=None, help="fine-tune: start from this servable checkpoint"
    )
    p.add_argument(
        "--keep",
        choices=["best", "last"],
        default="best",
        help="best.pt is the epoch of best validation MAE, or the last epoch (then the "
        "validation crops never choose the weights, and compare fairly with --baseline)",
    )
    p.add_argument(
        "--baseline",
        type=Path,
        default=None,
        help="also score this checkpoint on the same validation crops (with --tta)",
    )
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/angle_<input>)")
    p.add_argument("--export", type=Path, default=None, help="copy best.pt here at the end")
    p.add_argument("--resume", type=Path, default=None, help="continue from a last.pt")
    p.add_argument("--no-progress", action="store_true")
    return p


@dataclass
class TrainState:
    """What one run trains and carries across epochs (and across --resume)."""

    net: AngleNet
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.OneCycleLR
    rng: np.random.Generator
    start_epoch: int = 1
    best: float = float("inf")  # best validation MAE so far (deg)


def load_data(
    data: list[Path], input_kind: str, val: list[Path] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Train crops as stored and validation crops already as network input.

    Validation is the ``test`` split (never trained on); it is converted once here, while
    training crops stay RGB because the augmentation converts them after each random flip.
    """
    train_x, train_y = load_crops(data, "train")
    val_rgb, val_y = load_crops(val or data, "test")
    val_x = np.stack([to_input(c, input_kind) for c in val_rgb])
    log.info("train %d crops, validation %d crops (%s)", len(train_x), len(val_x), input_kind)
    return train_x, train_y, val_x, val_y


def build_state(args: argparse.Namespace, n_train: int, rng: np.random.Generator) -> TrainState:
    """A fresh network, AdamW and one-cycle schedule, or all of them restored from --resume.

    The schedule spans every epoch, so a resumed run must restore it (and the rng) to go on
    exactly where last.pt stopped.
    """
    net = AngleNet(channels=in_channels(args.input))
    if args.init:  # fine-tuning: the architecture and weights of a servable checkpoint
        net = load_checkpoint(args.init, expect_input=args.input).net
        net.train()
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps = (n_train + args.batch_size - 1) // args.batch_size
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=args.lr, total_steps=args.epochs * steps, pct_start=0.15
    )
    state = TrainState(net, opt, sched, rng)
    if args.resume:
        saved = torch.load(args.resume, map_location="cpu", weights_only=False)
        net.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        sched.load_state_dict(saved["scheduler"])
        rng.bit_generator.state = saved["rng"]
        state.start_epoch, state.best = saved["epoch"] + 1, saved["best"]
    return state


def save_last(state: TrainState, epoch: int, hparams: dict, path: Path) -> None:
    """Write the full training state after an epoch, so --resume can continue from it."""
    torch.save(
        {
            "model": state.net.state_dict(),
            "optimizer": state.opt.state_dict(),
            "scheduler": state.sched.state_dict(),
            "rng": state.rng.bit_generator.state,
            "epoch": epoch,
            "best": state.best,
            "args": hparams,
        },
        path,
    )


def train_epochs(
    args: argparse.Namespace,
    state: TrainState,
    sets: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    hparams: dict,
    out: Path,
    t0: float,
) -> int:
    """Train and validate epoch by epoch, logging each and keeping best.pt and last.pt.

    Returns the last epoch run (stopping early once --max-minutes is spent); a non-finite
    loss propagates as NonFiniteLoss.
    """
    train_x, train_y, val_x, val_y = sets
    augment = TrainAugment(args.input, p_rotate=args.p_rotate, color=not args.no_color)
    bar = tqdm(
        range(state.start_epoch, args.epochs + 1),
        desc=f"train {args.input}",
        unit="epoch",
        disable=args.no_progress,
        file=sys.stderr,
    )
    epoch = state.start_epoch - 1
    with (out / "log.jsonl").open("a" if args.resume else "w") as logf:
        for epoch in bar:
            loss = train_one_epoch(
                state.net,
                state.opt,
                state.sched,
                train_x,
                train_y,
                augment,
                state.rng,
                args.batch_size,
                epoch,
                progress=not args.no_progress,
            )
            val = error_stats(predict(state.net, val_x, tta="none"), val_y)
            row = {
                "epoch": epoch,
                "loss": round(loss, 6),
                "lr": state.sched.get_last_lr()[0],
                "val_mae_deg": val["mae_deg"],
                "val_p95_deg": val["p95_deg"],
                "val_max_deg": val["max_deg"],
                "minutes": round((time.monotonic() - t0) / 60, 2),
            }
            logf.write(json.dumps(row) + "\n")
            logf.flush()
            bar.set_postfix(loss=f"{loss:.5f}", val_mae=f"{val['mae_deg']:.3f}")
            if val["mae_deg"] < state.best or args.keep == "last":
                state.best = min(state.best, val["mae_deg"])
                save_checkpoint(
                    out / "best.pt",
                    state.net,
                    args.input,
                    make_model_id(args.input, state.net),
                    args=hparams,
                    epoch=epoch,
                    metrics={"val_notta": val},
                )
            save_last(state, epoch, hparams, out / "last.pt")
            if args.max_minutes and time.monotonic() - t0 > 60 * args.max_minutes:
                log.warning("time budget of %.1f min spent after epoch %d", args.max_minutes, epoch)
                break
    return epoch


def finish(
    args: argparse.Namespace,
    out: Path,
    val: tuple[np.ndarray, np.ndarray],
    epoch: int,
    minutes: float,
) -> dict:
    """Validate best.pt with --tta, record that in it, export it, and summarise the run.

    The per-epoch choice uses no TTA (cheap); the figure the checkpoint carries is the one the
    eval preset gives.
    """
    val_x, val_y = val
    best_model = load_checkpoint(out / "best.pt", expect_input=args.input)
    final = error_stats(predict(best_model.net, val_x, tta=args.tta), val_y)
    meta = best_model.meta
    save_checkpoint(
        out / "best.pt",
        best_model.net,
        args.input,
        best_model.model_id,
        args=meta["args"],
        epoch=meta["epoch"],
        metrics={**meta["metrics"], f"val_{args.tta}": final},
        extra={"train_minutes": round(minutes, 2), "epochs_run": epoch},
    )
    if args.export:
        args.export.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / "best.pt", args.export)
    baseline = {}
    if args.baseline:
        base = load_checkpoint(args.baseline, expect_input=args.input)
        baseline = {
            "baseline_model": base.model_id,
            "baseline_val": error_stats(predict(base.net, val_x, tta=args.tta), val_y),
        }
    return baseline | {
        "input": args.input,
        "model": best_model.model_id,
        "best_epoch": meta["epoch"],
        "epochs_run": epoch,
        "train_minutes": round(minutes, 2),
        "val": final,
        "checkpoint": str(args.export or out / "best.pt"),
    }


def main(argv: list[str] | None = None) -> int:
    """Train, validate every epoch, keep the best, report JSON on stdout."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(levelname)s %(message)s")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    data = args.data or [Path("data/angle")]
    out = args.out or Path(f"runs/angle_{args.input}")
    out.mkdir(parents=True, exist_ok=True)

    sets = load_data(data, args.input, args.val)
    state = build_state(args, len(sets[0]), rng)
    hparams = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    hparams["data"] = [str(d) for d in data]
    hparams["val"] = [str(d) for d in args.val] if args.val else None
    hparams["train_crops"] = len(sets[0])

    t0 = time.monotonic()
    try:
        epoch = train_epochs(args, state, sets, hparams, out, t0)
    except NonFiniteLoss as err:
        log.error("%s", err)
        return 1
    minutes = (time.monotonic() - t0) / 60
    print(json.dumps(finish(args, out, sets[2:], epoch, minutes)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
