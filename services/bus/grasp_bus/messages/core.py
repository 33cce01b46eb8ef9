"""The contract's base: the Message class, the shared names and limits, and the codec.

The object, gripper and joint names live here once so every other module (and service)
derives from them; the validation helpers and the msgpack codec sit beside the base class
so each topic module depends on this one alone.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import msgspec
import numpy as np

from grasp_bus import keys
from grasp_bus.errors import BusError, ErrorCode

T = TypeVar("T", bound=msgspec.Struct)


# The names of the objects a pick can ask for and of the grippers the sim can mount, defined
# once: the sim's catalogue, the CLI's choices, the detector's classes, the dataset's categories
# and every validate() derive from these.
OBJECT_NAMES = ("cylinder", "parallelepiped", "toroid")


GRIPPER_NAMES = ("two", "three")


ARM_JOINT_NAMES = ("shoulder", "elbow", "lift", "wrist")  # joint order everywhere


ENCODINGS = ("rgb8", "mono8", "jpeg")


MAX_DISTRACTORS = 6  # unknown objects a scene may hold (the sim's catalogue has this many)


MAX_IMAGE_SIDE = 4096
# The side (px) of the sim's square camera frames, defined once: the sim renders at it by
# default (grasp_sim.catalogue.IMAGE_SIZE) and the detector's networks are trained at it.
FRAME_SIZE = 224


class Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every bus message: unknown fields are rejected, not silently dropped."""

    def validate(self) -> None:
        """Check invariants the type system cannot express; raise BusError(BAD_REQUEST)."""


def _bad(msg: str) -> BusError:
    return BusError(ErrorCode.BAD_REQUEST, msg)


def _finite(name: str, values: Any) -> None:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise _bad(f"{name} contains NaN or infinity")


def _nonfinite_path(value: Any, path: str) -> str | None:
    """The path of the first NaN or infinity anywhere in a decoded message, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else path
    if isinstance(value, msgspec.Struct):
        for name in value.__struct_fields__:
            bad = _nonfinite_path(getattr(value, name), f"{path}.{name}")
            if bad:
                return bad
        return None
    if isinstance(value, dict):
        for k, v in value.items():
            bad = _nonfinite_path(v, f"{path}[{k!r}]")
            if bad:
                return bad
        return None
    if isinstance(value, list) and value:
        if isinstance(value[0], (float, int)) or (
            isinstance(value[0], list) and value[0] and isinstance(value[0][0], (float, int))
        ):
            try:  # numeric arrays (trajectories) in one vectorised check
                arr = np.asarray(value, dtype=float)
            except (ValueError, TypeError):
                arr = None
            if arr is not None:
                if np.all(np.isfinite(arr)):
                    return None
                idx = np.argwhere(~np.isfinite(arr))[0]
                return path + "".join(f"[{int(i)}]" for i in idx)
        for i, v in enumerate(value):
            bad = _nonfinite_path(v, f"{path}[{i}]")
            if bad:
                return bad
    return None


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's frame header, so nothing is decoded that is not wanted.

    A JPEG claiming 30000x30000 pixels in 1.5 KB would otherwise be decompressed (gigabytes)
    before any size check could look at it.
    """
    if not data.startswith(b"\xff\xd8"):
        raise _bad("image data is not a JPEG (no SOI marker)")
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise _bad(f"JPEG data does not decode: no marker at byte {i}")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        seg = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in _SOF:
            if i + 9 > len(data):
                break
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return w, h
        if marker == 0xDA or seg < 2:  # scan data before any frame header
            break
        i += 2 + seg
    raise _bad("JPEG data does not decode: no frame header (SOF) giving its size")


_encoder = msgspec.msgpack.Encoder()


_decoders: dict[type, msgspec.msgpack.Decoder] = {}


ENCODING_PREFIX = f"application/msgpack;grasp.{keys.VERSION}."


def encoding_of(msg: msgspec.Struct | type) -> str:
    """The Zenoh encoding every put and reply carries: the format and the message type.

    ``application/msgpack;grasp.v3.Frame``: generic tools can tell a Frame from a DetectReply.
    """
    name = msg.__name__ if isinstance(msg, type) else type(msg).__name__
    return ENCODING_PREFIX + name


def encode(msg: msgspec.Struct) -> bytes:
    """Encode a message to msgpack bytes."""
    return _encoder.encode(msg)


def decode(payload: bytes | bytearray | memoryview, typ: type[T]) -> T:
    """Decode and validate; raise BusError(BAD_REQUEST) naming the type and the problem.

    An empty payload is accepted for messages whose fields all have defaults.
    """
    data = bytes(payload)
    if not data:
        try:
            msg = typ()
        except TypeError:
            raise _bad(f"empty payload, expected a {typ.__name__}") from None
    else:
        dec = _decoders.get(typ)
        if dec is None:
            dec = _decoders[typ] = msgspec.msgpack.Decoder(typ)
        try:
            msg = dec.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError) as err:
            raise _bad(f"payload is not a valid {typ.__name__}: {err}") from None
    if isinstance(msg, Message):
        bad = _nonfinite_path(msg, typ.__name__)
        if bad:
            raise _bad(f"{bad} is NaN or infinity: every number on the bus must be finite")
        msg.validate()
    return msg
