r"""Train the angle CNN on grasp_sim angle crops (RGB or binary input).

    python -m grasp_angle.train --input rgb --data data/angle --data data/angle_s1 \
        --epochs 60 --out runs/angle_rgb --export services/angle/grasp_angle/weights/angle_rgb.pt

Validation uses the ``test`` split of the --data folders (never trained on). The run folder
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
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/angle_<input>)")
    p.add_argument("--export", type=Path, default=None, help="copy best.pt here at the end")
    p.add_argument("--resume", type=Path, default=None, help="continue from a last.pt")
    p.add_argument("--no-progress", action="store_true")
    return p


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

    train_x, train_y = load_crops(data, "train")
    val_rgb, val_y = load_crops(data, "test")
    val_x = np.stack([to_input(c, args.input) for c in val_rgb])
    log.info("train %d crops, validation %d crops (%s)", len(train_x), len(val_x), args.input)

    net = AngleNet(channels=in_channels(args.input))
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps = (len(train_x) + args.batch_size - 1) // args.batch_size
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=args.lr, total_steps=args.epochs * steps, pct_start=0.15
    )
    start_epoch, best = 1, float("inf")
    if args.resume:
        state = torch.load(args.resume, map_location="cpu", weights_only=False)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["rng"]
        start_epoch, best = state["epoch"] + 1, state["best"]
    augment = TrainAugment(args.input, p_rotate=args.p_rotate, color=not args.no_color)
    hparams = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    hparams["data"] = [str(d) for d in data]
    hparams["train_crops"] = len(train_x)

    t0 = time.monotonic()
    bar = tqdm(
        range(start_epoch, args.epochs + 1),
        desc=f"train {args.input}",
        unit="epoch",
        disable=args.no_progress,
        file=sys.stderr,
    )
    logf = (out / "log.jsonl").open("a" if args.resume else "w")
    epoch = start_epoch - 1
    try:
        for epoch in bar:
            loss = train_one_epoch(
                net,
                opt,
                sched,
                train_x,
                train_y,
                augment,
                rng,
                args.batch_size,
                epoch,
                progress=not args.no_progress,
            )
            val = error_stats(predict(net, val_x, tta="none"), val_y)
            row = {
                "epoch": epoch,
                "loss": round(loss, 6),
                "lr": sched.get_last_lr()[0],
                "val_mae_deg": val["mae_deg"],
                "val_p95_deg": val["p95_deg"],
                "val_max_deg": val["max_deg"],
                "minutes": round((time.monotonic() - t0) / 60, 2),
            }
            logf.write(json.dumps(row) + "\n")
            logf.flush()
            bar.set_postfix(loss=f"{loss:.5f}", val_mae=f"{val['mae_deg']:.3f}")
            if val["mae_deg"] < best:
                best = val["mae_deg"]
                save_checkpoint(
                    out / "best.pt",
                    net,
                    args.input,
                    make_model_id(args.input, net),
                    args=hparams,
                    epoch=epoch,
                    metrics={"val_notta": val},
                )
            torch.save(
                {
                    "model": net.state_dict(),
                    "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(),
                    "rng": rng.bit_generator.state,
                    "epoch": epoch,
                    "best": best,
                    "args": hparams,
                },
                out / "last.pt",
            )
            if args.max_minutes and time.monotonic() - t0 > 60 * args.max_minutes:
                log.warning("time budget of %.1f min spent after epoch %d", args.max_minutes, epoch)
                break
    except NonFiniteLoss as err:
        log.error("%s", err)
        return 1
    finally:
        logf.close()
    minutes = (time.monotonic() - t0) / 60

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
    summary = {
        "input": args.input,
        "model": best_model.model_id,
        "best_epoch": meta["epoch"],
        "epochs_run": epoch,
        "train_minutes": round(minutes, 2),
        "val": final,
        "checkpoint": str(args.export or out / "best.pt"),
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
