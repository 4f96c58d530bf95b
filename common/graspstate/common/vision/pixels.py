"""The pixels of an :class:`~graspstate.common.messages.Image` message, decoded once, here.

Encodings: ``jpeg`` and ``png`` (compressed), ``rgb8`` (H, W, 3) and ``mono8`` (H, W) raw.
Output: uint8, (H, W) grey or (H, W, 3) in OpenCV's BGR order. Needs OpenCV (``vision`` extra).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from graspstate.common.messages import Image

U8 = NDArray[np.uint8]


def image_pixels(image: Image, gray: bool = True) -> U8:
    """Decode ``image``; ``ValueError`` naming its stamp when the data does not decode or its
    size disagrees with the header's ``width`` x ``height``."""
    import cv2

    where = f"image stamped {image.stamp_ns}"
    if image.encoding in ("jpeg", "png"):
        flag = cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR
        decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), flag)
        if decoded is None:
            raise ValueError(f"{where}: its {image.encoding} data does not decode")
        out: U8 = np.asarray(decoded, dtype=np.uint8)
    else:
        channels = 3 if image.encoding == "rgb8" else 1
        expected = image.height * image.width * channels
        if len(image.data) != expected:
            raise ValueError(f"{where}: {len(image.data)} bytes of {image.encoding}, the header's "
                             f"{image.width}x{image.height} needs {expected}")
        raw = np.frombuffer(image.data, np.uint8).reshape(image.height, image.width, channels)
        if channels == 1:
            out = raw[:, :, 0] if gray else np.repeat(raw, 3, axis=2)
        else:
            code = cv2.COLOR_RGB2GRAY if gray else cv2.COLOR_RGB2BGR
            out = np.asarray(cv2.cvtColor(raw, code), dtype=np.uint8)
    if out.shape[:2] != (image.height, image.width):
        raise ValueError(f"{where}: decoded {out.shape[1]}x{out.shape[0]}, the header says "
                         f"{image.width}x{image.height}")
    return out
