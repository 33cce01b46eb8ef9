"""Box geometry, the one place for it: boxes are x1 y1 x2 y2 in pixels, as numpy arrays.

IoU is torchvision's (``torchvision.ops.box_iou``, in float64); intersection over a box's
own area (COCO's overlap with a crowd region) and the jitter of training boxes, which
torchvision does not have, are here beside it. The evaluation's matching and the verifier's
training crops both use these.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torchvision.ops import box_iou


def as_boxes(boxes: np.ndarray) -> np.ndarray:
    """Any box array (or list) as a float64 (N, 4) array."""
    return np.asarray(boxes, np.float64).reshape(-1, 4)


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) of boxes a (N, 4) and b (M, 4); 0 where both boxes are empty."""
    out = box_iou(torch.from_numpy(as_boxes(a)), torch.from_numpy(as_boxes(b)))
    return torch.nan_to_num(out, nan=0.0).numpy()


def ioa(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Share of each box of a (N, 4) inside each box of b (M, 4): an (N, M) matrix."""
    a, b = as_boxes(a), as_boxes(b)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    return inter / np.maximum(area_a[:, None], 1e-9)


def jitter(box: np.ndarray, rng: np.random.Generator, shift: float, scale: float) -> np.ndarray:
    """One box moved and resized at random, like a detector's imprecise box (float32).

    The centre moves by N(0, ``shift``) of the side, each side scales by exp(N(0, ``scale``)).
    """
    w, h = max(box[2] - box[0], 1.0), max(box[3] - box[1], 1.0)
    cx = (box[0] + box[2]) / 2 + rng.normal(0, shift) * w
    cy = (box[1] + box[3]) / 2 + rng.normal(0, shift) * h
    w *= math.exp(rng.normal(0, scale))
    h *= math.exp(rng.normal(0, scale))
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)
