"""The detector contract shared by the service, the evaluation and the benchmark.

A detector turns one uint8 RGB image (the sim's frame size) into grasp_bus Detections (label, score,
box x1 y1 x2 y2 in pixels) and names itself with a model id. Two implement it: the Faster
R-CNN (faster_rcnn) and the classic OpenCV pipeline (grasp_detector.classic).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import threading
from pathlib import Path
from typing import Protocol

import numpy as np

from grasp_bus.messages import (
    SCORE_THRESHOLD,
    VERIFIED_METRIC,
    VERIFIED_NO_CAMERA,
    VERIFIED_NONE,
    CameraModel,
    Detection,
)

MODELS = ("faster-rcnn", "classic")
DEFAULT_SCORE_THRESHOLD = SCORE_THRESHOLD  # the contract's, defined once
TTA = ("flips", "none")  # test-time views of the Faster R-CNN (and its verifier)
DEFAULT_TTA = "flips"


class Detector(Protocol):
    """What the service, evaluate and bench need from a detector."""

    model_id: str

    def detect(
        self,
        rgb: np.ndarray,
        score_threshold: float | None = None,
        camera: CameraModel | None = None,
    ) -> list[Detection]:
        """Detections in one uint8 RGB image, best first, at or above the threshold.

        ``camera``: the image's camera (focal length, height above the table), for detectors
        that read sizes in metres (a ``--metric`` verifier); without it they answer alone.
        """
        ...

    def verification(self, camera: CameraModel | None) -> str:
        """How detect() checks its boxes for an image with this camera (DetectReply's)."""
        ...


class FasterRCNNDetector:
    """A trained Faster R-CNN checkpoint behind the Detector contract (BN folded, eval mode).

    With a ``verifier`` checkpoint (the default when the shipped one exists) every raw
    detection is rescored by the crop verifier (grasp_detector.verifier);
    the model id then names both networks.

    With ``tta="flips"`` (the default) the Faster R-CNN also reads the frame mirrored left to
    right and top to bottom, in one batch, and the verifier averages each crop over four
    dihedral views (grasp_detector.verifier.VIEWS). Chosen on the validation sets (1,600
    images of seeds 110000-110015 and 110113): misses fell from 18 to 11 (low contrast 0.93
    -> 0.98, objects cut 50-75 % 0.93 -> 0.95) and false positives on unknown objects from
    0.020 to 0.010 per image; detect() takes 3-4x as long (34-37 against 11 ms p50, 2 threads).
    The model id then ends in ``+flips``; ``tta="none"`` is the single view.
    """

    def __init__(
        self,
        weights: str | Path,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
        verifier: str | Path | tuple[Path, ...] | None = None,
        tta: str = DEFAULT_TTA,
    ) -> None:
        import torch

        from grasp_detector.checkpoint import load_checkpoint
        from grasp_detector.model import CLASSES, fuse_for_inference

        self._torch = torch
        self.classes = CLASSES
        loaded = load_checkpoint(weights)
        self.model = fuse_for_inference(loaded.model)
        self.verifier = None
        if verifier is not None:
            from grasp_detector.checkpoint import load_verifiers
            from grasp_detector.verifier import rescore

            self.verifier = load_verifiers(verifier)
            self._rescore = rescore
        self._networks_id = (
            loaded.model_id
            if self.verifier is None
            else f"{loaded.model_id}+{self.verifier.model_id}"
        )
        self._set_tta(tta)
        self.config = loaded.config
        self.meta = loaded.meta
        self.path = loaded.path
        self.score_threshold = score_threshold
        self._lock = threading.Lock()  # one inference at a time: the threads are set per process

    def _set_tta(self, tta: str) -> None:
        from grasp_detector.verifier import VIEWS

        if tta not in TTA:
            raise ValueError(f"unknown test-time augmentation {tta!r} (known: {', '.join(TTA)})")
        self.tta = tta
        self.flips = tta == "flips"
        if self.verifier is not None:  # a copy: a with_tta twin shares the network, not views
            self.verifier = dataclasses.replace(self.verifier, views=VIEWS if self.flips else 1)
        self.model_id = self._networks_id + ("+flips" if self.flips else "")

    def with_tta(self, tta: str) -> FasterRCNNDetector:
        """The same networks with other test-time views (the service's stream uses one view).

        Nothing is loaded twice, and the twin shares this detector's lock: one inference at
        a time across both, as the torch threads are set per process.
        """
        twin = copy.copy(self)
        twin._set_tta(tta)
        return twin

    def network_output(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """The Faster R-CNN's raw boxes over its views, mapped back to the frame, unverified.

        The caller holds the lock and inference mode (raw(), raw_and_verified()).
        """
        from grasp_detector.presets import eval_preset

        views = flipped_views(rgb) if self.flips else [rgb]
        xs = [eval_preset(v, self.config.min_size) for v in views]
        outs = [{k: v.numpy() for k, v in o.items()} for o in self.model(xs)]
        return merge_flipped(outs, rgb.shape[1], rgb.shape[0]) if self.flips else outs[0]

    def raw_and_verified(
        self, rgb: np.ndarray, camera: CameraModel | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(the Faster R-CNN alone after per-class NMS, the same boxes after the verifier).

        One pass of the network serves both, under the lock: mining
        (grasp_detector_train.mine) keeps a box either of them scored. Needs a verifier.
        """
        if self.verifier is None:
            raise ValueError(f"{self.model_id} has no verifier to compare the network with")
        with self._lock, self._torch.inference_mode():
            out = self.network_output(rgb)
            verified = self._rescore(rgb, out, self.verifier, camera=camera)
            return class_nms(out), verified

    def verification(self, camera: CameraModel | None) -> str:
        """How raw() checks the boxes of an image with this camera (DetectReply.verification).

        "metric" where the verifier rescores, "no_camera" where it needs a camera and has none
        (the Faster R-CNN answers alone), "none" without a verifier. (A plain, non-metric
        verifier, served by nothing shipped, rescores without a camera and says "metric".)
        """
        if self.verifier is None:
            return VERIFIED_NONE
        if camera is None and self.verifier.needs_camera:
            return VERIFIED_NO_CAMERA
        return VERIFIED_METRIC

    def raw(self, rgb: np.ndarray, camera: CameraModel | None = None) -> dict[str, np.ndarray]:
        """All of the model's detections (score >= its box_score_thresh) as numpy arrays.

        Without a ``camera`` a metric verifier cannot read the crops in metres: the Faster
        R-CNN's own boxes and scores are returned (verification() says "no_camera").
        """
        verify = self.verification(camera) == VERIFIED_METRIC
        with self._lock, self._torch.inference_mode():
            out = self.network_output(rgb)
            if verify:
                out = self._rescore(rgb, out, self.verifier, camera=camera)
            elif self.flips:
                out = class_nms(out)
        return out

    def detect(
        self,
        rgb: np.ndarray,
        score_threshold: float | None = None,
        camera: CameraModel | None = None,
    ) -> list[Detection]:
        """Detections at or above ``score_threshold`` (default: the detector's), best first.

        ``camera``: the image's, for the metric verifier (without it: the Faster R-CNN alone).
        """
        thr = self.score_threshold if score_threshold is None else score_threshold
        r = self.raw(rgb, camera)
        return [
            Detection(
                label=self.classes[int(lab) - 1],
                score=round(float(s), 4),
                box=[round(float(v), 2) for v in box],
            )
            for box, lab, s in zip(r["boxes"], r["labels"], r["scores"], strict=True)
            if s >= thr
        ]


def flipped_views(rgb: np.ndarray) -> list[np.ndarray]:
    """The frame, mirrored left-right and mirrored top-bottom (contiguous copies)."""
    return [rgb, np.ascontiguousarray(rgb[:, ::-1]), np.ascontiguousarray(rgb[::-1])]


def merge_flipped(outs: list[dict[str, np.ndarray]], width: int, height: int) -> dict:
    """The raw detections of flipped_views' three views, mapped back to the frame, as one."""
    boxes = []
    for k, o in enumerate(outs):
        b = np.asarray(o["boxes"], np.float32).reshape(-1, 4).copy()
        if k == 1:
            b[:, [0, 2]] = width - b[:, [2, 0]]
        elif k == 2:
            b[:, [1, 3]] = height - b[:, [3, 1]]
        boxes.append(b)
    return {
        "boxes": np.concatenate(boxes),
        "labels": np.concatenate([np.asarray(o["labels"], np.int64) for o in outs]),
        "scores": np.concatenate([np.asarray(o["scores"], np.float32) for o in outs]),
    }


def class_nms(out: dict[str, np.ndarray], iou: float = 0.5) -> dict[str, np.ndarray]:
    """Per-class NMS (the Faster R-CNN's own rule), best first: merged views without a verifier."""
    import torch
    from torchvision.ops import batched_nms

    keep = batched_nms(
        torch.from_numpy(out["boxes"]),
        torch.from_numpy(out["scores"]),
        torch.from_numpy(out["labels"]),
        iou,
    ).numpy()
    return {k: v[keep] for k, v in out.items()}


def make_detector(
    model: str,
    weights: str | Path | None = None,
    score_threshold: float = DEFAULT_SCORE_THRESHOLD,
    verifier: str | Path | tuple[Path, ...] | None = "default",
    tta: str = DEFAULT_TTA,
) -> Detector:
    """Build the detector ``model`` names ('faster-rcnn' or 'classic').

    ``verifier``: a verifier checkpoint, "default" (the shipped one, with the shipped
    detector weights; none with other weights) or None / "none" (the Faster R-CNN alone).
    ``tta``: "flips" (three views, FasterRCNNDetector) or "none"; the classic pipeline has one.
    """
    if model == "faster-rcnn":
        from grasp_detector.model import DEFAULT_WEIGHTS
        from grasp_detector.verifier import DEFAULT_VERIFIERS

        if str(verifier).lower() == "none":
            verifier = None
        elif verifier == "default":
            shipped = weights is None or Path(weights).resolve() == DEFAULT_WEIGHTS.resolve()
            verifier = DEFAULT_VERIFIERS if shipped else None
        return FasterRCNNDetector(weights or DEFAULT_WEIGHTS, score_threshold, verifier, tta)
    if model == "classic":
        from grasp_detector.classic import ClassicDetector

        return ClassicDetector(score_threshold=score_threshold)
    raise ValueError(f"unknown model {model!r} (known: {', '.join(MODELS)})")


def add_verifier_arg(p: argparse.ArgumentParser) -> None:
    """``--verifier PATH|default|none`` and ``--tta flips|none``: service, evaluate, bench."""
    p.add_argument(
        "--verifier",
        default="default",
        help="crop verifier checkpoint, or several joined by commas (their probabilities "
        "averaged); 'default' = the shipped ones (with the shipped detector weights), "
        "'none' = the Faster R-CNN alone",
    )
    p.add_argument(
        "--tta",
        choices=TTA,
        default=DEFAULT_TTA,
        help="test-time views: 'flips' = the frame and its two mirror images in one batch, "
        "each crop verified in four turns (3-4x the time, fewer misses and false "
        "positives); 'none' = one view",
    )
