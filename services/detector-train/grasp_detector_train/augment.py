"""Training augmentation for the Faster R-CNN: dihedral turns, colour jitter, sensor noise.

The camera looks straight down, so the eight flips/quarter turns of the image are all scenes
the sim could render, and their boxes transform exactly; colour jitter (brightness,
contrast, saturation, hue) covers the sim's random colours and lights. The served package
keeps only the inference transform (grasp_detector.presets), which this ends in.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from grasp_detector.presets import to_tensor


def dihedral(
    rgb: np.ndarray, boxes: np.ndarray, k: int, flip: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate by k quarter turns (counter-clockwise), then mirror left-right if ``flip``.

    Boxes are (N, 4) x1, y1, x2, y2 in pixels of a square image.
    """
    side = rgb.shape[1]
    out, b = rgb, boxes.astype(np.float32).copy()
    for _ in range(k % 4):
        out = np.rot90(out)
        b = np.stack([b[:, 1], side - b[:, 2], b[:, 3], side - b[:, 0]], axis=1)
    if flip:
        out = out[:, ::-1]
        b = np.stack([side - b[:, 2], b[:, 1], side - b[:, 0], b[:, 3]], axis=1)
    return np.ascontiguousarray(out), b.reshape(-1, 4)


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter, in a fixed order (cheap on a CPU)."""
    img = rgb.astype(np.float32)
    b = 1 + strength * rng.uniform(-0.25, 0.25)
    c = 1 + strength * rng.uniform(-0.25, 0.25)
    img = (img - img.mean()) * c + img.mean() * b
    img = np.clip(img, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.int16)
    if rng.random() < 0.5:
        hsv[..., 0] = (hsv[..., 0] + int(rng.integers(0, 180))) % 180
    s = 1 + strength * rng.uniform(-0.25, 0.25)
    hsv[..., 1] = np.clip(hsv[..., 1] * s, 0, 255)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)


class TrainPreset:
    """Random dihedral transform + colour jitter + a little sensor noise, boxes kept exact."""

    def __init__(self, dihedral: bool = True, color: float = 1.0, noise: float = 2.0) -> None:
        self.dihedral = dihedral
        self.color = color
        self.noise = noise

    def __call__(
        self, rgb: np.ndarray, boxes: np.ndarray, rng: np.random.Generator
    ) -> tuple[torch.Tensor, np.ndarray]:
        """One augmented sample: (3, H, W) float tensor and its (N, 4) boxes."""
        if self.dihedral:
            rgb, boxes = dihedral(rgb, boxes, int(rng.integers(4)), bool(rng.integers(2)))
        if self.color > 0:
            rgb = color_jitter(rgb, rng, self.color)
        t = to_tensor(rgb)
        if self.noise > 0:
            t.add_(torch.randn_like(t), alpha=float(rng.uniform(0, self.noise)) / 255.0)
            t.clamp_(0, 1)
        return t, boxes
