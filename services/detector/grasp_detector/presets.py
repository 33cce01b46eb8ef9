"""Train and eval transforms; the service imports the eval preset, so it serves what was measured.

Train: the camera looks straight down, so the eight flips/quarter turns of the image are
all scenes the sim could render, and their boxes transform exactly; colour jitter
(brightness, contrast, saturation, hue) covers the sim's random colours and lights.
Eval: an RGB uint8 224x224 image as a float tensor in [0, 1]; the model normalises it.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from grasp_detector.model import IMAGE_SIZE


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) RGB -> float (3, H, W) in [0, 1].

    A read-only frame (one decoded straight from a bus payload) is copied first: torch
    cannot wrap a read-only array without a warning.
    """
    rgb = np.require(rgb, requirements=["C_CONTIGUOUS", "WRITEABLE"])
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


def check_image(rgb: np.ndarray, size: int = IMAGE_SIZE) -> None:
    """Raise ValueError unless ``rgb`` is a uint8 (size, size, 3) array."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected a uint8 RGB image (H, W, 3), got {rgb.dtype} {rgb.shape}")
    if rgb.shape[:2] != (size, size):
        raise ValueError(
            f"the detector takes {size}x{size} images (the sim's frames), "
            f"got {rgb.shape[1]}x{rgb.shape[0]}"
        )


def eval_preset(rgb: np.ndarray, size: int = IMAGE_SIZE) -> torch.Tensor:
    """The inference transform: check the size, convert; no resizing, no normalisation here."""
    check_image(rgb, size)
    return to_tensor(rgb)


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
