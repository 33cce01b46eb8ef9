"""Checkpoints of the detector's two networks, written and read in one place.

Two formats, both a plain dict of tensors and plain Python values (str, int, float, list,
dict): ``grasp-detector/1`` (the Faster R-CNN: weights, ModelConfig, training args, epoch,
metrics) and ``grasp-verifier/1`` (the crop verifier: weights and its metadata). Both are
read with ``torch.load(weights_only=True)`` (read_state), so a checkpoint can hold tensors and
those plain values (and paths, in the training arguments of older runs) but never an object
whose unpickling runs code; the shipped ones need nothing beyond the plain values.
Every problem (missing, unreadable, another format, weights that do not fit) is a
CheckpointError with the path in its message.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path, PosixPath, PurePosixPath
from typing import Any

import torch
from torch import nn
from torchvision.models.detection import FasterRCNN

from grasp_detector.model import CLASSES, ModelConfig, build_model
from grasp_detector.verifier import CROP, Verifier, VerifierEnsemble, VerifierNet

DETECTOR_FORMAT = "grasp-detector/1"
VERIFIER_FORMAT = "grasp-verifier/1"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or not a grasp-detector checkpoint."""


def _weights_id(state_dict: dict[str, torch.Tensor]) -> str:
    """8 hex of the SHA-256 of the serialised weights."""
    buf = io.BytesIO()
    torch.save(state_dict, buf)
    return hashlib.sha256(buf.getvalue()).hexdigest()[:8]


# The one non-tensor, non-builtin type a checkpoint may hold: training arguments of runs made
# before every path in them was written as a string (--verifier-data DIR in last.pt/final.pt).
SAFE_TYPES = [PurePosixPath, PosixPath]


def read_state(path: str | Path) -> Any:
    """torch.load on the CPU with weights_only=True, paths allowed; errors are torch's own."""
    with torch.serialization.safe_globals(SAFE_TYPES):
        return torch.load(path, map_location="cpu", weights_only=True)


# --- the Faster R-CNN -----------------------------------------------------------------------


@dataclass
class LoadedModel:
    """A model ready for inference and what its checkpoint says about it."""

    model: FasterRCNN
    model_id: str
    config: ModelConfig
    meta: dict[str, Any]
    path: str


def make_model_id(model: nn.Module, backbone: str) -> str:
    """``faster-rcnn-<backbone>-<8 hex of the weights>``: names exactly what is served."""
    weights = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return f"faster-rcnn-{backbone}-{_weights_id(weights)}"


def save_checkpoint(
    path: Path,
    model: nn.Module,
    config: ModelConfig,
    args: dict[str, Any],
    epoch: int,
    metrics: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> str:
    """Write a servable checkpoint (weights, config, training args, epoch, metrics)."""
    model_id = make_model_id(model, config.backbone)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": DETECTOR_FORMAT,
            "model": model.state_dict(),
            "config": config.to_dict(),
            "model_id": model_id,
            "classes": list(CLASSES),
            "args": args,
            "epoch": epoch,
            "metrics": metrics or {},
            **(extra or {}),
        },
        path,
    )
    return model_id


def load_checkpoint(path: str | Path) -> LoadedModel:
    """Rebuild the model a checkpoint describes, in eval mode; raise CheckpointError if bad."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        state = read_state(path)
    except Exception as err:  # noqa: BLE001 (any unpickling failure means the same to a user)
        raise CheckpointError(f"{path} is not a readable torch checkpoint: {err}") from None
    if not isinstance(state, dict) or state.get("format") != DETECTOR_FORMAT:
        raise CheckpointError(f"{path} is not a grasp-detector checkpoint")
    if list(state.get("classes", [])) != list(CLASSES):
        raise CheckpointError(f"{path} has classes {state.get('classes')}, expected {CLASSES}")
    config = ModelConfig.from_dict(state["config"])
    model = build_model(config.backbone, config)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as err:
        raise CheckpointError(f"{path} does not match its own config: {err}") from None
    model.eval()
    meta = {k: v for k, v in state.items() if k not in ("model",)}
    return LoadedModel(model, state["model_id"], config, meta, str(path))


# --- the crop verifier ----------------------------------------------------------------------


def save_verifier(net: VerifierNet, path: Path, meta: dict[str, Any]) -> str:
    """Write a verifier checkpoint; its id is a hash of the weights."""
    model_id = f"verifier-{_weights_id(net.state_dict())}"
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": VERIFIER_FORMAT,
            "model_id": model_id,
            "state_dict": net.state_dict(),
            "meta": meta,
        },
        path,
    )
    return model_id


def load_verifier(path: str | Path) -> Verifier:
    """Load a checkpoint written by save_verifier (eval mode); CheckpointError otherwise."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"verifier checkpoint {path} does not exist")
    try:
        ck = read_state(path)
    except Exception as err:  # noqa: BLE001 (any unpickling failure means the same to a user)
        raise CheckpointError(f"cannot read verifier checkpoint {path}: {err}") from err
    if not isinstance(ck, dict) or ck.get("format") != VERIFIER_FORMAT:
        raise CheckpointError(
            f"{path} is not a grasp-detector verifier checkpoint ({VERIFIER_FORMAT})"
        )
    meta = ck["meta"]
    net = VerifierNet(
        tuple(meta["widths"]),
        geometry=bool(meta.get("geometry")),
        crop=int(meta.get("crop", CROP)),
        box_channel=bool(meta.get("box_channel")),
    )
    try:
        net.load_state_dict(ck["state_dict"])
    except RuntimeError as err:
        raise CheckpointError(f"{path} does not match its own widths: {err}") from None
    net.eval()
    return Verifier(net, ck["model_id"], ck["meta"])


def load_verifiers(paths: str | Path | tuple | list) -> Verifier | VerifierEnsemble:
    """One verifier, or an ensemble of several (a sequence, or paths joined by commas)."""
    if isinstance(paths, str) and "," in paths:
        paths = [p for p in paths.split(",") if p.strip()]
    if isinstance(paths, (str, Path)):
        return load_verifier(paths)
    members = tuple(load_verifier(Path(str(p).strip())) for p in paths)
    if not members:
        raise CheckpointError("no verifier checkpoint given")
    return members[0] if len(members) == 1 else VerifierEnsemble(members)
