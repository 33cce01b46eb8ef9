"""What the network sees, in training and in serving: one place, so both agree.

Angles are degrees in [0, 180), from image +x towards image up (grasp_robotics.crops). Under the
image transforms used here a label maps as a -> s * a + o (mod 180): rotating the picture
counter-clockwise by r (as displayed) adds r, a left-right or up-down mirror gives 180 - a.
The eight exact (pixel-permuting) transforms of the square serve both as training
augmentation and as test-time augmentation (predict all eight, map back, average on the
doubled circle).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from grasp_robotics.crops import CROP_SIZE, binarize

# (k quarter turns counter-clockwise, then mirror left-right?) -> label map a -> s * a + o
DIHEDRAL: tuple[tuple[int, bool], ...] = tuple((k, f) for f in (False, True) for k in range(4))
TTA_MODES = {"none": DIHEDRAL[:1], "flip": (DIHEDRAL[0], DIHEDRAL[4]), "dihedral": DIHEDRAL}
DEFAULT_TTA = "dihedral"


def dihedral_image(
    img: np.ndarray, k: int, flip: bool, axes: tuple[int, int] = (0, 1)
) -> np.ndarray:
    """Rotate ``k`` quarter turns counter-clockwise (as displayed), then mirror left-right."""
    out = np.rot90(img, k, axes=axes)
    if flip:
        out = np.flip(out, axis=axes[1])
    return np.ascontiguousarray(out)


def dihedral_label(deg: np.ndarray | float, k: int, flip: bool) -> np.ndarray:
    """The label of a crop after dihedral_image(crop, k, flip)."""
    a = np.asarray(deg, dtype=float) + 90.0 * k
    if flip:
        a = 180.0 - a
    return a % 180.0


def dihedral_unlabel(deg: np.ndarray | float, k: int, flip: bool) -> np.ndarray:
    """Inverse of dihedral_label: the original crop's angle from the transformed crop's."""
    a = np.asarray(deg, dtype=float)
    if flip:
        a = 180.0 - a
    return (a - 90.0 * k) % 180.0


def rotate_crop(
    img: np.ndarray, deg: float, scale: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Rotate counter-clockwise by ``deg`` (as displayed) about the centre; label gets + deg.

    Pixels from outside the crop repeat the edge, as grasp_robotics.crops.square_crop pads.
    """
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(deg), float(scale))
    m[:, 2] += shift
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def to_input(crop_rgb: np.ndarray, input_kind: str) -> np.ndarray:
    """The array a network of ``input_kind`` takes, from an RGB crop (binary: crops.binarize)."""
    return binarize(crop_rgb) if input_kind == "binary" else crop_rgb


def resize_crop(img: np.ndarray, input_kind: str) -> np.ndarray:
    """Bring a square crop of any size to 50x50 as grasp_robotics.crops does (binary stays 0/255)."""
    h, w = img.shape[:2]
    if (h, w) != (CROP_SIZE, CROP_SIZE):
        interp = cv2.INTER_AREA if max(h, w) > CROP_SIZE else cv2.INTER_LINEAR
        img = cv2.resize(img, (CROP_SIZE, CROP_SIZE), interpolation=interp)
    if input_kind == "binary":
        img = np.where(img > 127, 255, 0).astype(np.uint8)
    return img


def to_tensor(batch: np.ndarray) -> torch.Tensor:
    """uint8 (N, H, W, 3) or (N, H, W) -> float (N, C, H, W) centred on 0."""
    x = torch.from_numpy(np.require(batch, requirements=["C", "W"]))  # copies read-only buffers
    x = x.unsqueeze(-1) if x.ndim == 3 else x
    return x.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)


def mean_angle(deg: np.ndarray, axis: int = 0) -> np.ndarray:
    """Mean of angles on the 180-degree circle (mean of unit vectors at 2a)."""
    a = np.radians(np.asarray(deg, dtype=float) * 2.0)
    m = np.arctan2(np.sin(a).mean(axis=axis), np.cos(a).mean(axis=axis))
    return (np.degrees(m) / 2.0) % 180.0


@torch.inference_mode()
def predict(
    net: torch.nn.Module, crops: np.ndarray, tta: str = DEFAULT_TTA, batch: int = 256
) -> np.ndarray:
    """Angles (N,) in [0, 180) of 50x50 network inputs (N, 50, 50[, 3]) uint8.

    This is the eval preset: the evaluation and the service both call it.
    """
    from grasp_angle.model import decode_angle

    if tta not in TTA_MODES:
        raise ValueError(f"tta {tta!r} not one of {', '.join(TTA_MODES)}")
    net.eval()
    crops = np.asarray(crops, dtype=np.uint8)
    transforms = TTA_MODES[tta]
    n = len(crops)
    if n == 0:
        return np.zeros(0)
    # every transform of a chunk of crops in one forward pass (one crop: one batch of 8)
    chunk = max(1, batch // len(transforms))
    preds = []
    for i in range(0, n, chunk):
        part = crops[i : i + chunk]
        x = np.concatenate([dihedral_image(part, k, f, axes=(1, 2)) for k, f in transforms])
        preds.append(decode_angle(net(to_tensor(x))).reshape(len(transforms), len(part)))
    pred = np.concatenate(preds, axis=1)
    per_t = [dihedral_unlabel(pred[j], k, f) for j, (k, f) in enumerate(transforms)]
    return mean_angle(np.stack(per_t), axis=0)


@dataclass
class TrainAugment:
    """Training augmentation of an RGB crop and its label (binary: binarised afterwards).

    A random exact dihedral transform always; with probability ``p_rotate`` a rotation by any
    angle with a little scale and shift jitter (what a detector box adds); colour jitter and
    channel shuffles for RGB so the colour of the object is no cue.
    """

    input_kind: str = "rgb"
    p_rotate: float = 0.5
    scale: float = 0.08
    shift: float = 2.0
    color: bool = True

    def __call__(
        self, crop: np.ndarray, deg: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        """One augmented (input array, label) pair."""
        img, a = crop, float(deg)
        if rng.random() < self.p_rotate:
            r = float(rng.uniform(-180.0, 180.0))
            s = float(np.exp(rng.uniform(-self.scale, self.scale)))
            sh = rng.uniform(-self.shift, self.shift, size=2)
            img, a = rotate_crop(img, r, s, (float(sh[0]), float(sh[1]))), a + r
        k, flip = DIHEDRAL[int(rng.integers(len(DIHEDRAL)))]
        img, a = dihedral_image(img, k, flip), float(dihedral_label(a, k, flip))
        if self.input_kind == "binary":
            return binarize(img), a
        if self.color:
            img = img[..., rng.permutation(3)].astype(np.float32)
            img = img * rng.uniform(0.8, 1.2) + rng.uniform(-20, 20)
            img = np.clip(img, 0, 255).astype(np.uint8)
        return img, a
