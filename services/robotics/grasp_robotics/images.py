"""Bus images to arrays: rgb8 and mono8 reshaped, JPEG decoded with OpenCV.

The contract (grasp_bus.messages.Image) only checks sizes and headers; decoding lives here so
grasp_bus needs no OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np

from grasp_bus.errors import BusError, ErrorCode
from grasp_bus.messages import Image


def image_to_array(image: Image) -> np.ndarray:
    """Decode ``image`` to a uint8 array (H, W, 3) or (H, W); BusError(BAD_REQUEST) if it can't."""
    image.validate()
    if image.encoding == "jpeg":
        try:
            arr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        except cv2.error as err:
            raise BusError(
                ErrorCode.BAD_REQUEST, f"JPEG data does not decode: {str(err).strip()[:200]}"
            ) from None
        if arr is None:
            raise BusError(ErrorCode.BAD_REQUEST, "JPEG data does not decode")
        return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    shape = (
        (image.height, image.width, 3) if image.encoding == "rgb8" else (image.height, image.width)
    )
    return np.frombuffer(image.data, np.uint8).reshape(shape)
