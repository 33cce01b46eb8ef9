"""Crop verifier: the second look that tells our three objects from unknown look-alikes.

Faster R-CNN's box head sees each proposal as a 7x7 cell of stride-8 features. That was
enough to find and box the objects (AP@.5 >= 0.99) but not to tell a cylinder's flat top from
a ball, an ellipsoid or a hexagonal prism of the same size seen from above: those were almost
all of its false positives. The verifier re-reads every detection from the image itself: a
square crop around the box at full resolution (``CROP`` px, ``CONTEXT`` x the box side, as
R-CNN did before RoI pooling), classified by a small CNN into background, the three classes
and ``unknown`` (any other object). The detection keeps its box and takes the verifier's
class and probability as its label and score; background and unknown reject it.

This module is what the service runs: the crop, the network and the rescoring. Its
checkpoints are read and written by grasp_detector.checkpoint, and it is trained by
grasp_detector_train.verifier_train.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torchvision.ops import nms

from grasp_bus.messages import CameraModel, camera_height
from grasp_detector.model import CLASSES, WEIGHTS_DIR

CROP = 32
WIDTHS = (24, 48, 96)
CONTEXT = 1.3  # crop side / longer box side
LABELS = ("background", *CLASSES, "unknown")  # verifier classes; 0 and 4 reject a detection
UNKNOWN = len(LABELS) - 1
GEOMETRY = 4  # box_geometry's features
VIEWS = 4  # dihedral views a crop is averaged over at test time (detect's tta="flips")
# --metric crops: the height above the table the window is measured at (the focal length is the
# image's own camera's, DetectRequest.camera)
METRIC_DEPTH = 0.03
DEFAULT_VERIFIER = WEIGHTS_DIR / "verifier.pt"
# the served verifiers, averaged (VerifierEnsemble): 8 + 7 min, with the 30-min Faster R-CNN
# the 45-min budget (issue 15, ninth round)
DEFAULT_VERIFIERS = (DEFAULT_VERIFIER, WEIGHTS_DIR / "verifier2.pt")


def metric_side(height: float, metric: float, fx: float) -> float:
    """Pixels that ``metric`` metres span at ``METRIC_DEPTH`` above the table, seen from above.

    ``height``: the camera's above the table (m); ``fx``: its focal length (px).
    A crop at least this wide shows every object no larger than ``metric`` at its true size
    relative to the others: a cylinder's top, a flat disc and a ball of one size in pixels
    then differ in the crop as they do on the table (issue 15: a fixed crop hid this).
    """
    depth = height - METRIC_DEPTH
    if not np.isfinite(depth) or depth <= 0.01:
        raise ValueError(f"camera height {height} m is not above the objects")
    if not np.isfinite(fx) or fx <= 0:
        raise ValueError(f"focal length {fx} px is not positive")
    return fx * metric / depth


def crop_boxes(
    rgb: np.ndarray,
    boxes: np.ndarray,
    size: int = CROP,
    context: float = CONTEXT,
    min_side: float = 0.0,
    box_channel: bool = False,
) -> np.ndarray:
    """(N, size, size, 3) uint8 square crops centred on each box, ``context`` x its longer side.

    ``min_side`` (px): no crop is narrower (metric_side). Pixels beyond the image are black,
    so a crop also shows where the frame cuts the object. ``box_channel``: a fourth channel
    holds the box itself (box_mask).
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    out = np.zeros((len(boxes), size, size, 4 if box_channel else 3), np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(boxes):
        side = max(max(x2 - x1, y2 - y1, 4.0) * context, min_side)
        s = size / side
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        m = np.array([[s, 0, size / 2 - s * cx], [0, s, size / 2 - s * cy]], np.float64)
        out[i, ..., :3] = cv2.warpAffine(
            rgb,
            m,
            (size, size),
            flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0),
        )
        if box_channel:
            h = size / 2
            out[i, ..., 3] = box_mask(
                size, (x1 - cx) * s + h, (y1 - cy) * s + h, (x2 - cx) * s + h, (y2 - cy) * s + h
            )
    return out


def box_mask(size: int, x1: float, y1: float, x2: float, y2: float) -> np.ndarray:
    """(size, size) uint8: 255 x the share of each pixel the box (crop pixels) covers.

    Why: a metric crop shows an object's true size, but a dark object in a shadow, or one
    coloured like the table, has edges too faint to measure (issue 15's last whole-object
    misses: dark cylinders from above in the arm's shadow, taken for the unknown disc); the
    detector's box is still tight (IoU 0.96-0.98), so its size, drawn into the crop, stays
    readable however faint the object.
    """
    edges = np.arange(size + 1, dtype=np.float64)
    cover_x = np.clip(np.minimum(edges[1:], x2) - np.maximum(edges[:-1], x1), 0, 1)
    cover_y = np.clip(np.minimum(edges[1:], y2) - np.maximum(edges[:-1], y1), 0, 1)
    return np.round(255 * np.outer(cover_y, cover_x)).astype(np.uint8)


class VerifierNet(nn.Module):
    """Three conv stages (24, 48, 96 channels) on a square crop, FC 128, five logits.

    On the 32x32 crop about 0.25 M parameters and 6 M multiply-adds: it trains in minutes on
    two CPU cores and checks the ten detections of a frame in about a millisecond. ``crop``
    (a multiple of 8) is the crop's side in pixels; a checkpoint records it.
    """

    def __init__(
        self,
        widths: tuple[int, int, int] = (24, 48, 96),
        hidden: int = 128,
        geometry: bool = False,
        crop: int = CROP,
        box_channel: bool = False,
    ) -> None:
        super().__init__()
        if crop % 8:
            raise ValueError(f"crop side {crop} is not a multiple of 8")
        w1, w2, w3 = widths
        self.geometry = geometry  # also read where the box is in the frame and how big
        self.crop = crop
        self.box_channel = box_channel  # a fourth input channel: the box (box_mask)
        cin = 4 if box_channel else 3

        def cbr(cin: int, cout: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]

        self.features = nn.Sequential(
            *cbr(cin, w1),
            nn.MaxPool2d(2),  # 16
            *cbr(w1, w2),
            nn.MaxPool2d(2),  # 8
            *cbr(w2, w3),
            nn.MaxPool2d(2),  # 4
        )
        self.head = nn.Sequential(
            nn.Flatten(),  # (a no-op on the flat input; kept so checkpoints keep their keys)
            nn.Linear(w3 * (crop // 8) ** 2 + (GEOMETRY if geometry else 0), hidden),
            nn.ReLU(),
            nn.Dropout(0.1),
            nn.Linear(hidden, len(LABELS)),
        )
        self.register_buffer("mean", torch.full((1, cin, 1, 1), 0.5))
        self.register_buffer("std", torch.full((1, cin, 1, 1), 0.25))

    def forward(self, x: torch.Tensor, g: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 3 or 4, crop, crop) float in [0, 1] (and (N, GEOMETRY) geometry) -> (N, 5) logits."""
        f = self.features((x - self.mean) / self.std).flatten(1)
        if self.geometry:
            f = torch.cat([f, g], dim=1)
        return self.head(f)


def box_geometry(boxes: np.ndarray, size: int) -> np.ndarray:
    """(N, GEOMETRY) float32: box centre offset from the frame's centre and side lengths.

    ``size``: the frame's width (px).
    In units of half the frame (so -1..1 across it). A crop is scaled to a fixed size, which
    hides how big the object looks and where it lies; from above a cylinder is a disc like an
    unknown one, and near the border its side wall shows, like a lying capsule's. Where and
    how big tells them apart (the camera looks straight down, so the sizes are comparable).
    """
    b = np.asarray(boxes, np.float32).reshape(-1, 4)
    half = size / 2
    return np.stack(
        [
            (b[:, 0] + b[:, 2]) / 2 / half - 1,
            (b[:, 1] + b[:, 3]) / 2 / half - 1,
            (b[:, 2] - b[:, 0]) / half,
            (b[:, 3] - b[:, 1]) / half,
        ],
        axis=1,
    ).astype(np.float32)


def to_batch(crops: np.ndarray) -> torch.Tensor:
    """(N, H, W, C) uint8 -> (N, C, H, W) float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)


def turn_geometry(g: np.ndarray, k: int = 1, mirror: bool = False) -> np.ndarray:
    """box_geometry rows after ``k`` quarter turns of the crop, then a mirror if ``mirror``.

    As if the whole frame had been turned (counter-clockwise, then left-right): a quarter turn maps the centre offset (dx, dy) to (dy, -dx) and swaps the sides; a
    mirror negates dx. Training's augment and the test-time dihedral_views both use it.
    """
    g = np.array(g, np.float32)
    for _ in range(k % 4):
        g = g[..., [1, 0, 3, 2]] * np.array([1, -1, 1, 1], np.float32)
    if mirror:
        g[..., 0] = -g[..., 0]
    return g


def dihedral_views(
    x: torch.Tensor, g: np.ndarray | None, n: int
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The first ``n`` (1, 2, 4, 8) dihedral views of crops ``x`` (N, 3, H, W), stacked.

    Views: quarter turns k = 0, 1, 2, 3 counter-clockwise, each as it is and mirrored left to
    right (order: k=0, k=0 mirrored, k=1, k=1 mirrored, ...); the box geometry ``g``
    (N, GEOMETRY) turns with its crop (turn_geometry); None stays None. The verifier trains
    on all eight (augment), so each is a fair second look.
    """
    if n not in (1, 2, 4, 8):
        raise ValueError(f"views must be 1, 2, 4 or 8, not {n}")
    xs, gs = [], []
    for v in range(n):
        k, mirror = divmod(v, 2)
        xk = torch.rot90(x, k, (2, 3))
        xs.append(xk.flip(3) if mirror else xk)
        if g is not None:
            gs.append(turn_geometry(g, k, bool(mirror)))
    return torch.cat(xs), None if g is None else torch.from_numpy(np.concatenate(gs))


@dataclass
class Verifier:
    """A trained VerifierNet with its checkpoint's id and metadata."""

    net: VerifierNet
    model_id: str
    meta: dict[str, Any]
    views: int = 1  # 1, 2, 4 or 8 dihedral views per crop, averaged (dihedral_views)

    @torch.inference_mode()
    def probabilities(
        self, rgb: np.ndarray, boxes: np.ndarray, camera: CameraModel | None = None
    ) -> np.ndarray:
        """(N, 5) class probabilities (LABELS order) of the boxes in one image.

        ``camera`` (the image's: focal length and height above the table) is needed by a
        ``--metric`` checkpoint.
        """
        if len(boxes) == 0:
            return np.zeros((0, len(LABELS)), np.float32)
        side = self.min_side(camera)
        x = to_batch(
            crop_boxes(rgb, boxes, self.net.crop, self.context, side, self.net.box_channel)
        )
        # only a --geometry checkpoint reads the box's place and size (none is served)
        g = box_geometry(boxes, rgb.shape[1]) if self.net.geometry else None
        xs, gs = dihedral_views(x, g, self.views)
        logits = self.net(xs, gs)
        return F.softmax(logits, dim=1).view(self.views, len(x), -1).mean(0).numpy()

    @property
    def context(self) -> float:
        """Crop side / longer box side this checkpoint was trained with."""
        return float(self.meta.get("context", CONTEXT))

    @property
    def metric(self) -> float:
        """The metric window (m) of the crops, 0 where they are scaled to the box only."""
        return float(self.meta.get("metric") or 0.0)

    @property
    def needs_camera(self) -> bool:
        """Whether every image must come with its camera (a metric window)."""
        return bool(self.metric)

    def min_side(self, camera: CameraModel | None) -> float:
        """The narrowest crop (px) for this image: metric_side, or 0 without a window."""
        if not self.metric:
            return 0.0
        if camera is None:
            raise ValueError(
                f"verifier {self.model_id} crops a {self.metric} m window and needs the "
                "image's camera (DetectRequest.camera)"
            )
        return metric_side(camera_height(camera), self.metric, camera.fx)


@dataclass
class VerifierEnsemble:
    """Several verifiers read every crop and their class probabilities are averaged.

    Why: verifiers trained on different data and crops err on different boxes. On the
    validation sets (issue 15, fifth round), behind the ``--shadow-negatives`` detector, the
    shipped verifier with one trained on mined mistakes and a wider crop (context 1.8) left
    4 hard-case misses and 11 false positives in 800 unknown-object images, where either
    alone left 9 / 22 or 4 / 24. Served since the ninth round (DEFAULT_VERIFIERS): two
    box-channel metric verifiers, 8 + 7 min, missed 2 whole objects of 7,311 and made 22
    false positives in 2,000 unknown-object images on four development seeds, where the
    single verifier served before them missed 6 and made 26 (weights/CHANGELOG.md).
    """

    members: tuple[Verifier, ...]
    views: int = 1  # every member reads this many views (set once here, not per frame)

    def __post_init__(self) -> None:
        self.members = tuple(replace(m, views=self.views) for m in self.members)

    @property
    def needs_camera(self) -> bool:
        """Whether any member reads metric crops."""
        return any(m.needs_camera for m in self.members)

    @property
    def model_id(self) -> str:
        """The members' ids joined by '+', in order."""
        return "+".join(m.model_id for m in self.members)

    def probabilities(
        self, rgb: np.ndarray, boxes: np.ndarray, camera: CameraModel | None = None
    ) -> np.ndarray:
        """(N, 5) class probabilities: the mean of the members' (each with its own crop)."""
        return np.mean([m.probabilities(rgb, boxes, camera) for m in self.members], axis=0)


def rescore(
    rgb: np.ndarray,
    out: dict[str, np.ndarray],
    verifier: Verifier | VerifierEnsemble,
    nms_iou: float = 0.5,
    camera: CameraModel | None = None,
) -> dict[str, np.ndarray]:
    """Rescore a detector's raw output with the verifier; class-agnostic NMS.

    The verifier says whether a box holds one of the three classes: the score is its
    probability of the most probable class (background and unknown lower it). Where that
    class differs from the detector's, the score is also multiplied by the detector's score
    for that box (both networks must support the box; on the validation sets this removed a
    third of the remaining false positives and lost no object), and the box keeps the
    detector's class: on the validation sets (1,800 scenes of seeds 24, 110000-110015 and
    110113) every one of the 31 such relabellings that scored >= 0.5 was wrong, 29 of them
    where the detector had the class right, nearly all a small object beside a larger one
    that filled the verifier's crop (the occluded case). Boxes overlapping a better one at
    IoU >= ``nms_iou`` are dropped, since the detector may have boxed one object once per
    class.
    """
    if camera is None and verifier.needs_camera:
        # checked before the boxes, so an empty frame is refused like any other
        raise ValueError(
            f"verifier {verifier.model_id} reads metric crops and needs the image's camera "
            "(DetectRequest.camera)"
        )
    boxes = np.asarray(out["boxes"], np.float32).reshape(-1, 4)
    if len(boxes) == 0:
        return {
            "boxes": boxes,
            "labels": np.zeros(0, np.int64),
            "scores": np.zeros(0, np.float32),
        }
    p = verifier.probabilities(rgb, boxes, camera)[:, 1 : 1 + len(CLASSES)]
    labels = np.asarray(out["labels"], np.int64)
    scores = p.max(axis=1).astype(np.float32)
    disagree = p.argmax(axis=1) + 1 != labels
    scores[disagree] *= np.asarray(out["scores"], np.float32)[disagree]
    keep = nms(torch.from_numpy(boxes), torch.from_numpy(scores), nms_iou).numpy()
    return {"boxes": boxes[keep], "labels": labels[keep], "scores": scores[keep]}
