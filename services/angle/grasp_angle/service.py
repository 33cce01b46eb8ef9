"""grasp-angle on the bus: ``estimate`` (a crop in, an angle out) and ``reload`` (new weights).

The estimator holds one model per input kind and swaps one atomically on reload, only after
the new checkpoint has loaded and passed its checks: a broken file is refused and the old
model keeps serving, so the acquisition loop can push checkpoints without a restart.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import zenoh

from grasp_angle.model import (
    INPUTS,
    CheckpointError,
    LoadedModel,
    checkpoint_bytes,
    load_checkpoint,
)
from grasp_angle.presets import DEFAULT_TTA, TTA_MODES, predict, resize_crop
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    ReloadReply,
    ReloadRequest,
    WeightsReply,
    WeightsRequest,
)
from grasp_robotics.images import image_to_array
from grasp_runtime.server import Handler, Service

log = logging.getLogger("grasp-angle")

MIN_SIDE = 16  # smaller crops carry no usable angle
MAX_SIDE = 512  # a crop, not a frame: grasp_robotics.crops makes 50x50
MAX_ESTIMATE_PAYLOAD = 1024 * 1024  # a 512x512 rgb8 crop plus framing
ENCODINGS = {"rgb": ("rgb8", "jpeg"), "binary": ("mono8",)}


def _bad(msg: str) -> BusError:
    return BusError(ErrorCode.BAD_REQUEST, msg)


def crop_array(req: AngleRequest) -> np.ndarray:
    """The request's crop as the 50x50 network input, or BusError(BAD_REQUEST) saying why not."""
    img = req.image
    allowed = ENCODINGS[req.input]
    if img.encoding not in allowed:
        hint = (
            " (send input='binary' for a mask)"
            if req.input == "rgb"
            else " (a mask from grasp_robotics.crops.binarize; send input='rgb' for a colour crop)"
        )
        raise _bad(
            f"the {req.input} model takes {' or '.join(allowed)} crops, got {img.encoding}{hint}"
        )
    w, h = img.width, img.height
    if not (min(w, h) >= MIN_SIDE and max(w, h) <= MAX_SIDE):
        raise _bad(f"crop {w}x{h} outside {MIN_SIDE}..{MAX_SIDE} pixels a side (50x50 expected)")
    if abs(w - h) > max(1, 0.05 * max(w, h)):
        raise _bad(
            f"crop {w}x{h} is not square: resizing it would change the angle "
            "(make it with grasp_robotics.crops.square_crop)"
        )
    arr = image_to_array(img)
    if arr.shape[:2] != (h, w):
        raise _bad(
            f"image says {w}x{h} but its {img.encoding} data decodes to "
            f"{arr.shape[1]}x{arr.shape[0]}"
        )
    if req.input == "rgb" and arr.ndim != 3:
        raise _bad(f"the rgb model takes colour crops, this {img.encoding} decodes to grey")
    arr = resize_crop(arr, req.input)
    if req.input == "binary" and not arr.any():
        raise _bad("binary crop has no object pixels (all zero)")
    return arr


class AngleEstimator:
    """The models and the two operations, independent of the bus (tests call it directly)."""

    def __init__(self, models: dict[str, LoadedModel], tta: str = DEFAULT_TTA) -> None:
        if tta not in TTA_MODES:
            raise ValueError(f"tta {tta!r} not one of {', '.join(TTA_MODES)}")
        for kind, m in models.items():
            if m.input != kind:
                raise ValueError(f"a {m.input} model given for {kind}")
        self._models = dict(models)
        self._reload_lock = threading.Lock()
        self.tta = tta

    def model(self, kind: str) -> LoadedModel:
        """The model serving ``kind`` now."""
        m = self._models.get(kind)
        if m is None:
            served = ", ".join(sorted(self._models)) or "none"
            raise BusError(ErrorCode.NOT_FOUND, f"no {kind} model loaded (serving: {served})")
        return m

    def estimate(self, req: AngleRequest) -> AngleReply:
        """Angle of one crop in [0, 180) degrees and the id of the model that gave it."""
        m = self.model(req.input)  # read once: a concurrent reload never mixes two models
        x = crop_array(req)
        angle = float(predict(m.net, x[None], tta=self.tta)[0])
        return AngleReply(angle_deg=round(angle, 4), model=m.model_id)

    def weights(self, req: WeightsRequest) -> WeightsReply:
        """The checkpoint served for ``req.input``, as bytes (fine-tuning starts from it)."""
        m = self.model(req.input)
        return WeightsReply(model=m.model_id, input=m.input, checkpoint=checkpoint_bytes(m))

    def reload(self, req: ReloadRequest) -> ReloadReply:
        """Load, check and swap in a checkpoint; refuse (and keep the old one) if it fails."""
        with self._reload_lock:
            old = self._models.get(req.input)
            old_id = old.model_id if old else ""
            try:
                new = load_checkpoint(req.path, expect_input=req.input)
            except CheckpointError as err:
                keep = f"still serving {old_id}" if old else "no model loaded"
                raise _bad(f"refused checkpoint: {err}; {keep}") from None
            self._models[req.input] = new
        log.info(
            "reloaded %s model: %s -> %s (%s)", req.input, old_id or "none", new.model_id, req.path
        )
        return ReloadReply(model=new.model_id, input=req.input, previous=old_id)


class AngleService:
    """Serve an AngleEstimator under grasp/angle/v3/ (estimate, reload)."""

    def __init__(
        self,
        session: zenoh.Session,
        estimator: AngleEstimator,
        workers: int = 2,
        instance: str | None = None,
    ) -> None:
        self.estimator = estimator
        self.service = Service(
            session,
            "angle",
            {
                "estimate": Handler(
                    AngleRequest, estimator.estimate, max_payload=MAX_ESTIMATE_PAYLOAD
                ),
                "reload": Handler(ReloadRequest, estimator.reload, max_payload=16 * 1024),
                "weights": Handler(WeightsRequest, estimator.weights, max_payload=1024),
            },
            workers=workers,
            instance=instance,
        )

    def close(self) -> None:
        """Stop answering and withdraw the liveliness token."""
        self.service.close()


def load_models(paths: dict[str, str]) -> dict[str, LoadedModel]:
    """Load the start-up checkpoints; a broken one stops the start with its reason."""
    return {
        kind: load_checkpoint(paths[kind], expect_input=kind) for kind in INPUTS if kind in paths
    }
