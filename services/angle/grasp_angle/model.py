"""The paper's regression CNN and its checkpoints.

Four convolutional layers, two fully connected layers and a regression output, on 50x50
crops. The output is (cos 2a, sin 2a): a parallelepiped seen from above looks the same at a
and a + 180, and on the doubled circle 179 and 1 degrees are neighbours, so the loss never
sees a jump at the wrap.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from grasp_robotics.crops import CROP_SIZE

INPUTS = ("rgb", "binary")
FORMAT = "grasp-angle/1"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = {kind: WEIGHTS_DIR / f"angle_{kind}.pt" for kind in INPUTS}


def in_channels(input_kind: str) -> int:
    """Channels the network takes for an input kind (RGB crop or binary mask)."""
    if input_kind not in INPUTS:
        raise ValueError(f"input {input_kind!r} not one of {', '.join(INPUTS)}")
    return 3 if input_kind == "rgb" else 1


class AngleNet(nn.Module):
    """Four conv blocks (conv 3x3, batch norm, ReLU, max-pool), FC 256, FC 2.

    Narrow on purpose (about 0.2 M parameters): it trains in minutes on two CPU cores and
    answers in about a millisecond. Weights live in channels-last layout (faster on CPU).
    """

    def __init__(
        self,
        channels: int = 3,
        widths: tuple[int, ...] = (16, 32, 64, 64),
        hidden: int = 256,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = channels
        side = CROP_SIZE
        for w in widths:
            layers += [
                nn.Conv2d(c, w, 3, padding=1, bias=False),
                nn.BatchNorm2d(w),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(2),
            ]
            c, side = w, side // 2
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(c * side * side, hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(hidden, 2),
        )
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, 50, 50) float -> (N, 2) unnormalised (cos 2a, sin 2a)."""
        return self.head(self.features(x))


def encode_angle(deg: np.ndarray | torch.Tensor | float) -> torch.Tensor:
    """Angle(s) in degrees -> (..., 2) targets (cos 2a, sin 2a)."""
    a = torch.as_tensor(deg, dtype=torch.float32) * (2 * math.pi / 180.0)
    return torch.stack([torch.cos(a), torch.sin(a)], dim=-1)


def decode_angle(out: torch.Tensor | np.ndarray) -> np.ndarray:
    """(..., 2) network outputs -> angles in degrees in [0, 180)."""
    v = torch.as_tensor(out, dtype=torch.float64)
    deg = torch.rad2deg(torch.atan2(v[..., 1], v[..., 0])) / 2.0
    return np.asarray(deg.remainder(180.0).numpy() % 180.0)


# --- checkpoints ------------------------------------------------------------------------


class CheckpointError(ValueError):
    """A checkpoint file that must not be served (missing, corrupt, wrong kind, NaN...)."""


@dataclass
class LoadedModel:
    """A network ready to serve, with what its checkpoint says about it."""

    net: AngleNet
    input: str
    model_id: str
    path: str
    meta: dict[str, Any] = field(default_factory=dict)


def _arch(net: AngleNet) -> dict[str, Any]:
    convs = [m for m in net.features if isinstance(m, nn.Conv2d)]
    fc = [m for m in net.head if isinstance(m, nn.Linear)]
    drop = next(m for m in net.head if isinstance(m, nn.Dropout))
    return {
        "channels": convs[0].in_channels,
        "widths": [m.out_channels for m in convs],
        "hidden": fc[0].out_features,
        "dropout": drop.p,
    }


def state_digest(net: nn.Module) -> str:
    """Short hash of the weights, so two checkpoints with the same weights share an id."""
    h = hashlib.sha256()
    for k, v in sorted(net.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().to(torch.float32).numpy().tobytes())
    return h.hexdigest()[:8]


def make_model_id(input_kind: str, net: nn.Module) -> str:
    """``angle-<input>-<UTC date>-<weights hash>``: says what it is and which weights."""
    return f"angle-{input_kind}-{time.strftime('%Y%m%d', time.gmtime())}-{state_digest(net)}"


def save_checkpoint(
    path: str | os.PathLike,
    net: AngleNet,
    input_kind: str,
    model_id: str,
    args: dict[str, Any] | None = None,
    epoch: int = 0,
    metrics: dict[str, Any] | None = None,
    half: bool = True,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write a servable checkpoint: weights (float16 by default, half the size) and metadata.

    The file is written next to the target and renamed, so a reader never sees half a file.
    """
    state = {
        k: (v.half() if half and v.is_floating_point() else v).detach().cpu().clone()
        for k, v in net.state_dict().items()
    }
    ckpt = {
        "format": FORMAT,
        "model_id": model_id,
        "input": input_kind,
        "arch": _arch(net),
        "state_dict": state,
        "args": dict(args or {}),
        "epoch": int(epoch),
        "metrics": dict(metrics or {}),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **(extra or {}),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def load_checkpoint(
    source: str | os.PathLike | bytes, expect_input: str | None = None
) -> LoadedModel:
    """Load and check a checkpoint; raise CheckpointError saying why it must not be served.

    ``source``: a file, or a checkpoint file's bytes (ReloadRequest.checkpoint: the caller
    and the service share no disk). Loads with ``weights_only=True`` (no code runs from it),
    rebuilds the network strictly, and runs one forward pass that must give finite numbers.
    """
    if isinstance(source, bytes):
        path = f"checkpoint of {len(source)} bytes"
        data: Any = io.BytesIO(source)
    else:
        path = data = str(source)
        if not os.path.isfile(path):
            raise CheckpointError(f"{path}: no such file")
    try:
        ckpt = torch.load(data, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for corrupt files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"{path}: format {got!r}, expected {FORMAT!r}")
    kind = ckpt.get("input")
    if kind not in INPUTS:
        raise CheckpointError(f"{path}: input {kind!r} not one of {', '.join(INPUTS)}")
    if expect_input is not None and kind != expect_input:
        raise CheckpointError(f"{path}: a {kind} model, expected a {expect_input} model")
    model_id = ckpt.get("model_id")
    if not isinstance(model_id, str) or not model_id:
        raise CheckpointError(f"{path}: no model_id")
    try:
        arch = dict(ckpt["arch"])
        if arch["channels"] != in_channels(kind):
            raise ValueError(f"{arch['channels']} input channels for a {kind} model")
        net = AngleNet(
            channels=int(arch["channels"]),
            widths=tuple(int(w) for w in arch["widths"]),
            hidden=int(arch["hidden"]),
            dropout=float(arch.get("dropout", 0.0)),
        )
        state = {
            k: v.float() if v.is_floating_point() else v for k, v in ckpt["state_dict"].items()
        }
        net.load_state_dict(state, strict=True)
        net.to(memory_format=torch.channels_last)
    except Exception as err:
        raise CheckpointError(f"{path}: weights do not fit the network ({err})") from None
    for k, v in net.state_dict().items():
        if v.is_floating_point() and not torch.isfinite(v).all():
            raise CheckpointError(f"{path}: tensor {k} contains NaN or infinity")
    net.eval()
    with torch.inference_mode():
        out = net(torch.zeros(1, arch["channels"], CROP_SIZE, CROP_SIZE))
    if not torch.isfinite(out).all():
        raise CheckpointError(f"{path}: forward pass gives non-finite output")
    meta = {k: ckpt.get(k) for k in ("args", "epoch", "metrics", "created", "arch")}
    return LoadedModel(net=net, input=kind, model_id=model_id, path=path, meta=meta)


def checkpoint_bytes(m: LoadedModel) -> bytes:
    """The servable checkpoint of a loaded model as bytes (what WeightsReply carries).

    Written from the weights in memory, so it is what is served even if the file on disk
    has changed since; loading it gives the same model id.
    """
    import tempfile

    with tempfile.TemporaryDirectory(prefix="grasp-angle-") as tmp:
        path = Path(tmp) / "served.pt"
        meta = m.meta or {}
        save_checkpoint(
            path,
            m.net,
            m.input,
            m.model_id,
            args=meta.get("args"),
            epoch=meta.get("epoch") or 0,
            metrics=meta.get("metrics"),
        )
        return path.read_bytes()
