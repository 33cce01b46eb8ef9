"""grasp-angle on the bus: estimate (frame and box in, angle out), reload, weights (as bytes).

Every reload is audited (grasp_runtime.audit: the checkpoint's sha256 and who asked), and
``audit`` returns the last ones.

The service cuts its own crop: the paper's square-padded crop around the detector's box
(grasp_robotics.crops.square_crop, binarized for the binary model), resized to the network's
50x50 input, so no caller crops and every caller feeds the network the same way.

The estimator holds one model per input kind and swaps one atomically on reload, only after
the new checkpoint has loaded and passed its checks: broken bytes are refused and the old
model keeps serving, so the acquisition loop can push checkpoints without a restart, from
any machine (the bytes travel in the request; no disk is shared).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import uuid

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
from grasp_bus import limits
from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import (
    AngleReply,
    AngleRequest,
    AuditRequest,
    Image,
    ReloadReply,
    ReloadRequest,
    WeightsReply,
    WeightsRequest,
)
from grasp_robotics.crops import MARGIN, binarize, square_crop
from grasp_robotics.images import image_to_array
from grasp_runtime.audit import AuditLog
from grasp_runtime.server import Handler, Service

log = logging.getLogger("grasp-angle")

MIN_BOX = 8.0  # px: a box whose longer side is shorter shows no usable angle
ENCODINGS = {"rgb": ("rgb8", "jpeg"), "binary": ("rgb8", "jpeg", "mono8")}


def _bad(msg: str) -> BusError:
    return BusError(ErrorCode.BAD_REQUEST, msg)


def reload_audit(req: ReloadRequest) -> tuple[str, list[str]]:
    """What the audit says of a reload: the kind, the checkpoint's size and sha256; who asks."""
    sha = hashlib.sha256(req.checkpoint).hexdigest()
    detail = f"{req.input} model, {len(req.checkpoint)} bytes, sha256 {sha}"
    return detail, [req.caller] if req.caller else []


def whole_image_box(width: int, height: int) -> list[float]:
    """The box whose square crop is the whole (square) image, for data that are crops already.

    square_crop pads a box by MARGIN; this box is that much smaller (and a hair less, so
    rounding never adds a pixel), centred.
    """
    half = min(width, height) / 2 / (1 + MARGIN) * (1 - 1e-6)
    cx, cy = width / 2, height / 2
    return [cx - half, cy - half, cx + half, cy + half]


def frame_array(req: AngleRequest) -> np.ndarray:
    """The request's image decoded (RGB, or a mono8 mask for binary), or BAD_REQUEST why not."""
    img = req.image
    allowed = ENCODINGS[req.input]
    if img.encoding not in allowed:
        raise _bad(
            f"the {req.input} model takes {' or '.join(allowed)} images, got {img.encoding}"
            + (" (send input='binary' for a mask)" if img.encoding == "mono8" else "")
        )
    arr = image_to_array(img)  # checks the byte count; decodes JPEG (BAD_REQUEST if it can't)
    if arr.shape[:2] != (img.height, img.width):
        raise _bad(
            f"image says {img.width}x{img.height} but its {img.encoding} data decodes to "
            f"{arr.shape[1]}x{arr.shape[0]}"
        )
    if img.encoding != "mono8" and arr.ndim != 3:
        raise _bad(f"the {req.input} model takes colour frames, this {img.encoding} is grey")
    return arr


def crop_for(req: AngleRequest) -> np.ndarray:
    """The network's 50x50 input for the request's box: the paper's square-padded crop.

    rgb: the colour crop; binary: that crop binarized (grasp_robotics.crops.binarize), or a
    mask's crop where the image is one already (mono8). BAD_REQUEST says what is wrong.
    """
    x1, y1, x2, y2 = req.box
    if max(x2 - x1, y2 - y1) < MIN_BOX:
        raise _bad(f"box {req.box} is under {MIN_BOX:g} px a side: too small to show an angle")
    arr = frame_array(req)
    crop = square_crop(arr, req.box)
    if req.input == "binary" and crop.ndim == 3:
        crop = binarize(crop)
    crop = resize_crop(crop, req.input)  # a no-op for 50x50; keeps a mask's crop binary
    if req.input == "binary" and not crop.any():
        raise _bad("binary crop has no object pixels (all zero)")
    return crop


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
        """Angle in [0, 180) degrees of the object in the box, and the model that gave it.

        With ``want_crop`` the reply carries the crop the network read (rgb8 or mono8).
        """
        m = self.model(req.input)  # read once: a concurrent reload never mixes two models
        x = crop_for(req)
        angle = float(predict(m.net, x[None], tta=self.tta)[0])
        crop = Image.from_array(x) if req.want_crop else None
        return AngleReply(angle_deg=round(angle, 4), model=m.model_id, crop=crop)

    def weights(self, req: WeightsRequest) -> WeightsReply:
        """The checkpoint served for ``req.input``, as bytes (fine-tuning starts from it)."""
        m = self.model(req.input)
        return WeightsReply(model=m.model_id, input=m.input, checkpoint=checkpoint_bytes(m))

    def reload(self, req: ReloadRequest) -> ReloadReply:
        """Load, check and swap in the checkpoint bytes; refuse (keeping the old) if they fail."""
        sha = hashlib.sha256(req.checkpoint).hexdigest()
        with self._reload_lock:
            old = self._models.get(req.input)
            old_id = old.model_id if old else ""
            try:
                new = load_checkpoint(req.checkpoint, expect_input=req.input)
            except CheckpointError as err:
                keep = f"still serving {old_id}" if old else "no model loaded"
                raise _bad(f"refused checkpoint: {err}; {keep}") from None
            self._models[req.input] = new
        log.info(
            "reloaded %s model: %s -> %s (sha256 %s)",
            req.input, old_id or "none", new.model_id, sha[:12],
        )  # fmt: skip
        return ReloadReply(model=new.model_id, input=req.input, previous=old_id, sha256=sha)


class AngleService:
    """Serve an AngleEstimator under grasp/angle/v3/ (estimate, reload, weights, audit)."""

    def __init__(
        self,
        session: zenoh.Session,
        estimator: AngleEstimator,
        workers: int = 2,
        instance: str | None = None,
    ) -> None:
        self.estimator = estimator
        self.instance = instance or uuid.uuid4().hex[:12]
        self.audit = AuditLog(session, "angle", self.instance)  # every reload, and who asked
        self.service = Service(
            session,
            "angle",
            {
                "estimate": Handler(
                    AngleRequest,
                    estimator.estimate,
                    max_payload=limits.request_limit("angle", "estimate"),
                ),
                "reload": Handler(
                    ReloadRequest,
                    self.audit.audited("reload", estimator.reload, reload_audit),
                    max_payload=limits.request_limit("angle", "reload"),
                ),
                "weights": Handler(WeightsRequest, estimator.weights, max_payload=1024),
                "audit": Handler(AuditRequest, self.audit.on_query),
            },
            workers=workers,
            instance=self.instance,
        )

    def close(self) -> None:
        """Stop answering and withdraw the liveliness token."""
        self.service.close()
        self.audit.close()


def load_models(paths: dict[str, str]) -> dict[str, LoadedModel]:
    """Load the start-up checkpoints; a broken one stops the start with its reason."""
    return {
        kind: load_checkpoint(paths[kind], expect_input=kind) for kind in INPUTS if kind in paths
    }
