"""The detector contract shared by the service, the evaluation and the benchmark.

A detector turns one uint8 RGB 224x224 image into grasp_bus Detections (label, score,
box x1 y1 x2 y2 in pixels) and names itself with a model id. Two implement it: the Faster
R-CNN (faster_rcnn) and the classic OpenCV pipeline (grasp_detector.classic).
"""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Protocol

import numpy as np

from grasp_bus.messages import Detection

MODELS = ("faster-rcnn", "classic")
DEFAULT_SCORE_THRESHOLD = 0.5


class Detector(Protocol):
    """What the service, evaluate and bench need from a detector."""

    model_id: str

    def detect(self, rgb: np.ndarray, score_threshold: float | None = None) -> list[Detection]:
        """Detections in one uint8 RGB image, best first, at or above the threshold."""
        ...


class FasterRCNNDetector:
    """A trained Faster R-CNN checkpoint behind the Detector contract (BN folded, eval mode).

    With a ``verifier`` checkpoint (the default when the shipped one exists) every raw
    detection is rescored by the crop verifier (grasp_detector.verifier);
    the model id then names both networks.
    """

    def __init__(
        self,
        weights: str | Path,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
        verifier: str | Path | None = None,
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
            from grasp_detector.checkpoint import load_verifier
            from grasp_detector.verifier import rescore

            self.verifier = load_verifier(verifier)
            self._rescore = rescore
        self.model_id = (
            loaded.model_id
            if self.verifier is None
            else f"{loaded.model_id}+{self.verifier.model_id}"
        )
        self.config = loaded.config
        self.meta = loaded.meta
        self.path = loaded.path
        self.score_threshold = score_threshold
        self._lock = threading.Lock()  # one inference at a time: the threads are set per process

    def raw(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """All of the model's detections (score >= its box_score_thresh) as numpy arrays."""
        from grasp_detector.presets import eval_preset

        x = eval_preset(rgb, self.config.min_size)
        with self._lock, self._torch.inference_mode():
            out = {k: v.numpy() for k, v in self.model([x])[0].items()}
            if self.verifier is not None:
                out = self._rescore(rgb, out, self.verifier)
        return out

    def detect(self, rgb: np.ndarray, score_threshold: float | None = None) -> list[Detection]:
        """Detections at or above ``score_threshold`` (default: the detector's), best first."""
        thr = self.score_threshold if score_threshold is None else score_threshold
        r = self.raw(rgb)
        return [
            Detection(
                label=self.classes[int(lab) - 1],
                score=round(float(s), 4),
                box=[round(float(v), 2) for v in box],
            )
            for box, lab, s in zip(r["boxes"], r["labels"], r["scores"], strict=True)
            if s >= thr
        ]


def make_detector(
    model: str,
    weights: str | Path | None = None,
    score_threshold: float = DEFAULT_SCORE_THRESHOLD,
    verifier: str | Path | None = "default",
) -> Detector:
    """Build the detector ``model`` names ('faster-rcnn' or 'classic').

    ``verifier``: a verifier checkpoint, "default" (the shipped one, with the shipped
    detector weights; none with other weights) or None / "none" (the Faster R-CNN alone).
    """
    if model == "faster-rcnn":
        from grasp_detector.model import DEFAULT_WEIGHTS
        from grasp_detector.verifier import DEFAULT_VERIFIER

        if str(verifier).lower() == "none":
            verifier = None
        elif verifier == "default":
            shipped = weights is None or Path(weights).resolve() == DEFAULT_WEIGHTS.resolve()
            verifier = DEFAULT_VERIFIER if shipped else None
        return FasterRCNNDetector(weights or DEFAULT_WEIGHTS, score_threshold, verifier)
    if model == "classic":
        from grasp_detector.classic import ClassicDetector

        return ClassicDetector(score_threshold=score_threshold)
    raise ValueError(f"unknown model {model!r} (known: {', '.join(MODELS)})")


def add_verifier_arg(p: argparse.ArgumentParser) -> None:
    """``--verifier PATH|default|none``, the same on the service, evaluate and bench."""
    p.add_argument(
        "--verifier",
        default="default",
        help="crop verifier checkpoint; 'default' = the shipped one (with the shipped "
        "detector weights), 'none' = the Faster R-CNN alone",
    )
