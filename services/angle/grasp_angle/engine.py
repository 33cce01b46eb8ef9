"""Training and evaluation steps shared by train.py and evaluate.py (torchvision-style).

Errors are folded onto the 180-degree circle by grasp_robotics.crops.angle_error_deg; outliers are
the boxplot's (beyond 1.5 IQR of the signed error), as the paper's figure 6 counts them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from grasp_angle.model import encode_angle
from grasp_angle.presets import TrainAugment, to_tensor
from grasp_robotics.crops import angle_error_deg


class NonFiniteLoss(RuntimeError):
    """Training diverged: stop with a message instead of saving NaN weights."""


def load_crops(
    dirs: list[Path] | list[str], split: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """RGB crops (N, 50, 50, 3) uint8 and labels (N,) from grasp_sim.dataset angle folders.

    ``split`` keeps only crops of that split ("train" / "test"); None keeps all.
    """
    crops, labels = [], []
    for d in map(Path, dirs):
        rows = json.loads((d / "labels.json").read_text())["crops"]
        for r in rows:
            if split is not None and r["split"] != split:
                continue
            img = cv2.imread(str(d / "rgb" / r["file"]), cv2.IMREAD_COLOR)
            if img is None:
                raise FileNotFoundError(f"{d / 'rgb' / r['file']} is missing or unreadable")
            crops.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            labels.append(float(r["angle_deg"]))
    if not crops:
        raise ValueError(f"no {split or 'any'} crops in {', '.join(map(str, dirs))}")
    return np.stack(crops), np.asarray(labels, dtype=np.float64)


def error_stats(pred: np.ndarray, true: np.ndarray) -> dict:
    """The issue's metrics of folded errors (degrees), plus the boxplot whisker range."""
    e = angle_error_deg(pred, true)
    ae = np.abs(e)
    q1, q3 = np.percentile(e, [25, 75])
    lo, hi = q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1)
    inl = e[(e >= lo) & (e <= hi)]
    return {
        "n": int(e.size),
        "mae_deg": round(float(ae.mean()), 4),
        "median_deg": round(float(np.median(ae)), 4),
        "p95_deg": round(float(np.percentile(ae, 95)), 4),
        "max_deg": round(float(ae.max()), 4),
        "mean_signed_deg": round(float(e.mean()), 4),
        "outliers": int(e.size - inl.size),
        "inlier_range_deg": [round(float(inl.min()), 4), round(float(inl.max()), 4)],
    }


def train_one_epoch(
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None,
    crops: np.ndarray,
    labels: np.ndarray,
    augment: TrainAugment,
    rng: np.random.Generator,
    batch_size: int,
    epoch: int,
    progress: bool = True,
) -> float:
    """One pass over shuffled, freshly augmented crops; returns the mean loss.

    MSE between the output and (cos 2a, sin 2a); a non-finite loss raises NonFiniteLoss.
    """
    net.train()
    order = rng.permutation(len(crops))
    total, seen = 0.0, 0
    steps = range(0, len(order), batch_size)
    bar = tqdm(steps, desc=f"epoch {epoch}", unit="batch", leave=False, disable=not progress)
    for start in bar:
        idx = order[start : start + batch_size]
        pairs = [augment(crops[i], labels[i], rng) for i in idx]
        x = to_tensor(np.stack([p[0] for p in pairs]))
        y = encode_angle(np.array([p[1] for p in pairs]))
        loss = nn.functional.mse_loss(net(x), y)
        if not math.isfinite(loss.item()):
            raise NonFiniteLoss(
                f"loss is {loss.item()} at epoch {epoch}, batch {start // batch_size}: "
                "lower --lr or check the data"
            )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        total += loss.item() * len(idx)
        seen += len(idx)
        bar.set_postfix(loss=f"{total / seen:.5f}")
    return total / max(seen, 1)
