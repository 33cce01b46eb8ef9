"""The inference transform: an RGB uint8 224x224 image as a float tensor in [0, 1].

The model normalises it. Training's augmentation (flips, turns, colour jitter) is
grasp_detector_train.augment; both end in to_tensor, so the service serves what was measured.
"""

from __future__ import annotations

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
