r"""Train the Faster R-CNN detector from scratch on grasp_sim detection data.

    python -m grasp_detector_train.train --data data/detection --data data/detection_s1 \
        --minutes 42 --out out/detector/compact --export out/detector/compact.pt

Validation uses the ``test`` split of the first --data folder (never trained on). The run
folder gets last.pt (full state, for --resume), best.pt (servable, best validation mAP),
final.pt (servable, end of the schedule), log.jsonl and RUN.md (a short summary); --export
copies final.pt to the path it names. With --minutes the cosine schedule runs on wall-clock
time, so the run ends annealed when its budget is spent.

The verifiers train apart (grasp_detector_train.verifier_train). The flags that made the
served weights are in services/detector-train/recipe.toml, and
``python -m grasp_detector_train.recipe replay`` runs them all in order.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from grasp_detector.checkpoint import read_state, save_checkpoint
from grasp_detector.model import BACKBONES, ModelConfig, build_model
from grasp_detector_train.augment import TrainPreset
from grasp_detector_train.engine import (
    DetectionSet,
    NonFiniteLoss,
    Schedule,
    concat_sets,
    evaluate,
    load_split,
    train_one_epoch,
)

log = logging.getLogger("grasp-detector.train")


def get_args_parser() -> argparse.ArgumentParser:
    """Training flags (the served detector's are in recipe.toml, not these defaults)."""
    p = argparse.ArgumentParser(
        prog="python -m grasp_detector_train.train", description=__doc__.split("\n\n")[0]
    )
    p.add_argument(
        "--data",
        action="append",
        type=Path,
        default=None,
        help="grasp_sim.dataset detection folder (repeatable; default data/detection)",
    )
    p.add_argument("--backbone", choices=BACKBONES, default="compact")
    p.add_argument("--epochs", type=int, default=200, help="upper bound on epochs")
    p.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="wall-clock budget; the schedule runs on time and training stops when it is spent",
    )
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--opt", choices=["adamw", "sgd"], default="adamw")
    p.add_argument("--lr", type=float, default=2e-3, help="peak learning rate")
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--warmup-steps", type=int, default=300)
    p.add_argument("--clip-grad", type=float, default=10.0)
    p.add_argument("--color", type=float, default=1.0, help="colour jitter strength (0 = off)")
    p.add_argument("--no-dihedral", action="store_true", help="no flips / quarter turns")
    p.add_argument(
        "--hard-negatives",
        type=int,
        default=8,
        help="RoIs per unknown-object box (from DIR/distractors.json) trained as background; 0 = off",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument(
        "--bf16",
        action="store_true",
        help="bfloat16 autocast of both stages' forward passes, float32 weights (AMX CPUs)",
    )
    p.add_argument("--eval-every", type=int, default=2, help="validate every N epochs (and last)")
    p.add_argument("--out", type=Path, default=Path("out/detector/run"), help="run folder")
    p.add_argument("--export", type=Path, default=None, help="copy final.pt to this path")
    p.add_argument("--resume", type=Path, default=None, help="continue from a last.pt")
    p.add_argument("--limit", type=int, default=None, help="train on the first N images (smoke)")
    p.add_argument(
        "--shadow-negatives",
        action="store_true",
        help="also train the datasets' shadow_boxes (bare cast shadows) as background RoIs",
    )
    p.add_argument(
        "--false-negatives",
        action="store_true",
        help="also train the datasets' false_boxes (a pair's mined false positives, "
        "grasp_detector_train.mine) as background RoIs",
    )
    p.add_argument("--no-progress", action="store_true")
    return p


def _dataset_seed(root: Path) -> int | None:
    summary = root / "summary.json"
    return json.loads(summary.read_text()).get("seed") if summary.is_file() else None


def write_model_card(path: Path, info: dict) -> None:
    """A short run summary (RUN.md): what was trained on what, with which command, how well, how long."""
    v = info["val"]
    lines = [
        f"# grasp-detector training run: {info['model_id']}",
        "",
        "Faster R-CNN (torchvision), four classes (cylinder, parallelepiped, toroid + background),",
        f"backbone `{info['backbone']}`, trained from scratch (no pretrained weights).",
        "",
        "## Training",
        f"- command: `{info['command']}`",
        f"- data: {', '.join(info['data'])} (dataset seeds {info['data_seeds']}), "
        f"{info['train_images']} training images; validation = test split of {info['data'][0]} "
        f"({info['val_images']} images)",
        f"- hard negatives: {info['hard_negative_boxes']} boxes of unknown objects, "
        f"{info['hard_negative_copies']} RoIs each, trained as background",
        f"- epochs run: {info['epochs_run']}, steps: {info['steps']}, batch {info['batch_size']}",
        f"- wall time: {info['train_minutes']:.1f} min on {info['machine']} "
        f"({info['threads']} torch threads; the CPU was shared)",
        f"- parameters: {info['parameters']:,}; checkpoint {info['checkpoint_mb']:.2f} MB",
        "",
        "## Validation (seed-0 test split, pycocotools)",
        f"- mAP@[.5:.95] {v['map']:.4f}, mAP@.5 {v['map50']:.4f}",
        "- AP@.5 per class: " + ", ".join(f"{k} {x:.4f}" for k, x in v["ap50"].items()),
        "",
        "## Evaluation on fresh sim seeds",
        "See `python -m grasp_detector_train.evaluate --weights <this file> --n 200 --seed 1000 --json`;",
        "the served weights' card is grasp_detector/weights/MODEL_CARD.md (grasp_detector_train.card).",
        "",
    ]
    path.write_text("\n".join(lines))


@dataclass
class Run:
    """One training run's state: what main() hands from one stage to the next."""

    args: argparse.Namespace
    train: DetectionSet
    val: DetectionSet
    config: ModelConfig
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    schedule: Schedule
    rng: np.random.Generator
    hparams: dict = field(default_factory=dict)
    start_epoch: int = 1
    best: float = -1.0
    t0: float = 0.0


def with_record_negatives(
    data: DetectionSet, fields: tuple[str, ...] = ("shadow_boxes",)
) -> list[np.ndarray]:
    """Each image's hard negatives with the boxes of its records' ``fields`` added.

    ``shadow_boxes`` lie on bare shadows: a detector trained on the gripper's shadow lying on
    objects took that shadow on the bare table for an object (weights/CHANGELOG.md, fourth round).
    ``false_boxes`` are a pair's own false positives on scenes it had not seen
    (grasp_detector_train.mine). Like the unknown objects' boxes, one overlapping a real object adds
    nothing (model.DetectorRoIHeads).
    """
    hard = data.hard or [np.zeros((0, 4), np.float32) for _ in data.images]
    return [
        np.concatenate([h, *(np.array(r.get(f, []), np.float32).reshape(-1, 4) for f in fields)])
        for h, r in zip(hard, data.records, strict=True)
    ]


def load_data(args: argparse.Namespace, roots: list[Path]) -> tuple[DetectionSet, DetectionSet]:
    """The train splits of ``roots`` as one set, and the validation set.

    Validation is the test split of the first root; ``--limit`` keeps the first N images.
    """
    t_load = time.monotonic()
    train = concat_sets([load_split(r, "train") for r in roots])
    val = load_split(roots[0], "test")
    if args.limit:
        for name in ("images", "boxes", "labels", "image_ids", "records"):
            setattr(train, name, getattr(train, name)[: args.limit])
        train.hard = train.hard[: args.limit] if train.hard else None
    fields = tuple(
        f
        for f, flag in (("shadow_boxes", "shadow_negatives"), ("false_boxes", "false_negatives"))
        if getattr(args, flag, False)
    )
    if fields:
        train.hard = with_record_negatives(train, fields)
    log.info(
        "train %d images from %s, validation %d images (loaded in %.0f s)",
        len(train),
        ", ".join(map(str, roots)),
        len(val),
        time.monotonic() - t_load,
    )
    return train, val


def make_run(args: argparse.Namespace, train: DetectionSet, val: DetectionSet) -> Run:
    """Model, optimizer and schedule as the flags say, resumed from ``--resume`` if given."""
    rng = np.random.default_rng(args.seed)
    config = ModelConfig.for_backbone(args.backbone)
    config.hard_negative_copies = args.hard_negatives
    model = build_model(args.backbone, config)
    if args.bf16:
        model = model.to(memory_format=torch.channels_last)
    params = [p for p in model.parameters() if p.requires_grad]
    if args.opt == "sgd":
        opt: torch.optim.Optimizer = torch.optim.SGD(
            params, lr=args.lr, momentum=0.9, weight_decay=args.weight_decay
        )
    else:
        opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=args.weight_decay)
    steps_per_epoch = len(train) // args.batch_size
    schedule = Schedule(
        opt,
        args.lr,
        args.warmup_steps,
        total_steps=None if args.minutes else args.epochs * steps_per_epoch,
        minutes=args.minutes,
    )
    run = Run(args, train, val, config, model, opt, schedule, rng)
    if args.resume:
        state = read_state(args.resume)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["rng"]
        schedule.steps = state["steps"]
        schedule.elapsed_before = state["elapsed"]
        run.start_epoch, run.best = state["epoch"] + 1, state["best"]
    return run


def make_hparams(
    args: argparse.Namespace, argv: list[str] | None, roots: list[Path], train: DetectionSet
) -> dict:
    """What every checkpoint records of the run: flags (plain values), data, command."""
    hparams = json.loads(json.dumps(vars(args), default=str))  # plain values: paths as str
    hparams["data"] = [str(d) for d in roots]
    hparams["data_seeds"] = [_dataset_seed(r) for r in roots]
    hparams["train_images"] = len(train)
    hparams["hard_negative_boxes"] = sum(len(h) for h in train.hard or [])
    hparams["command"] = "python -m grasp_detector_train.train " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    return hparams


def end_epoch(run: Run, epoch: int, losses: dict, finished: bool, logf) -> dict:
    """Validate (every --eval-every epochs and at the end), keep best.pt, log, write last.pt."""
    args, model = run.args, run.model
    val_metrics: dict = {}
    row = {
        "epoch": epoch,
        "steps": run.schedule.steps,
        "lr": run.opt.param_groups[0]["lr"],
        "minutes": round((time.monotonic() - run.t0) / 60, 2),
        **{k: round(v, 5) for k, v in losses.items()},
    }
    if epoch % args.eval_every == 0 or finished:
        val_metrics = evaluate(model, run.val)
        row |= {
            "val_map": round(val_metrics["map"], 4),
            "val_map50": round(val_metrics["map50"], 4),
        }
        if val_metrics["map"] > run.best:
            run.best = val_metrics["map"]
            save_checkpoint(
                args.out / "best.pt", model, run.config, run.hparams, epoch, {"val": val_metrics}
            )
    logf.write(json.dumps(row) + "\n")
    logf.flush()
    log.info("%s", json.dumps(row))
    torch.save(
        {
            "model": model.state_dict(),
            "optimizer": run.opt.state_dict(),
            "rng": run.rng.bit_generator.state,
            "epoch": epoch,
            "steps": run.schedule.steps,
            "elapsed": time.monotonic() - run.t0,
            "best": run.best,
            "args": run.hparams,
            "config": run.config.to_dict(),
        },
        args.out / "last.pt",
    )
    return val_metrics


def train_epochs(run: Run) -> tuple[int, dict]:
    """Epochs until the schedule or --epochs ends: (last epoch, its validation metrics).

    Raises NonFiniteLoss; last.pt then holds the last finite state.
    """
    args = run.args
    preset = TrainPreset(dihedral=not args.no_dihedral, color=args.color)
    epoch, val_metrics = run.start_epoch - 1, {}
    bar = tqdm(
        range(run.start_epoch, args.epochs + 1),
        desc="train",
        unit="epoch",
        disable=args.no_progress,
        file=sys.stderr,
    )
    with (args.out / "log.jsonl").open("a") as logf:
        for epoch in bar:
            losses = train_one_epoch(
                run.model,
                run.opt,
                run.schedule,
                run.train,
                preset,
                run.rng,
                args.batch_size,
                epoch,
                clip_grad=args.clip_grad,
                progress=not args.no_progress,
                bf16=args.bf16,
            )
            finished = run.schedule.done() or epoch == args.epochs
            validated = end_epoch(run, epoch, losses, finished, logf)
            if validated:
                val_metrics = validated
                bar.set_postfix(loss=f"{losses['loss']:.3f}", map=f"{val_metrics['map']:.3f}")
            if finished:
                break
    return epoch, val_metrics


def finish(run: Run, epoch: int, val_metrics: dict) -> dict:
    """final.pt, RUN.md and --export; the summary main() prints."""
    args, model = run.args, run.model
    minutes = (time.monotonic() - run.t0) / 60
    if not val_metrics:
        val_metrics = evaluate(model, run.val)
    steps = run.schedule.steps
    extra = {"train_minutes": round(minutes, 2), "epochs_run": epoch, "steps": steps}
    model_id = save_checkpoint(
        args.out / "final.pt", model, run.config, run.hparams, epoch, {"val": val_metrics}, extra
    )
    card = {
        "model_id": model_id,
        "backbone": args.backbone,
        "command": run.hparams["command"],
        "data": run.hparams["data"],
        "data_seeds": run.hparams["data_seeds"],
        "train_images": len(run.train),
        "val_images": len(run.val),
        "hard_negative_boxes": run.hparams["hard_negative_boxes"],
        "hard_negative_copies": args.hard_negatives,
        "epochs_run": epoch,
        "steps": steps,
        "batch_size": args.batch_size,
        "train_minutes": minutes,
        "machine": f"{os.cpu_count()}-core CPU",
        "threads": args.threads,
        "parameters": sum(p.numel() for p in model.parameters()),
        "checkpoint_mb": (args.out / "final.pt").stat().st_size / 1e6,
        "val": val_metrics,
    }
    write_model_card(args.out / "RUN.md", card)
    if args.export:  # the checkpoint only: the served card is made by grasp_detector_train.card
        args.export.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "final.pt", args.export)
    summary = {k: card[k] for k in ("model_id", "epochs_run", "steps", "train_minutes", "val")}
    summary["checkpoint"] = str(args.export or args.out / "final.pt")
    return summary


def main(argv: list[str] | None = None) -> int:
    """Train, validate, checkpoint; print a JSON summary on stdout."""
    args = get_args_parser().parse_args(argv)
    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(levelname)s %(message)s")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    roots = args.data or [Path("data/detection")]
    args.out.mkdir(parents=True, exist_ok=True)
    train, val = load_data(args, roots)
    n_hard = sum(len(h) for h in train.hard or [])
    log.info("%d unknown-object boxes as hard negatives (x%d)", n_hard, args.hard_negatives)
    run = make_run(args, train, val)
    run.hparams = make_hparams(args, argv, roots, train)
    run.t0 = time.monotonic() - (run.schedule.elapsed_before if args.resume else 0.0)
    try:
        epoch, val_metrics = train_epochs(run)
    except NonFiniteLoss as err:
        log.error("%s: stopping; last.pt holds the last finite state", err)
        return 1
    summary = finish(run, epoch, val_metrics)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
