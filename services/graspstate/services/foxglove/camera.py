"""Image decoding, AprilTag detection and the annotated snapshot: the parts of the Foxglove
bridge that need OpenCV (``vision`` extra) and Debian's ``libapriltag3``.

Pixels are OpenCV's (see :mod:`graspstate.common.vision.apriltag`). Detection is kept cheap: one
detector, quads found on the image decimated by 2, one bit error corrected (a small decode
table); the overlay is for a person looking, the estimator's vision service does its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from graspstate.common.log import get_logger
from graspstate.common.messages import Image
from graspstate.common.vision.apriltag import AprilTagDetector, AprilTagLibraryError, TagDetection
from graspstate.common.vision.pixels import image_pixels
from graspstate.services.foxglove.core import TagDetector
from graspstate.services.foxglove.scene import TAG_RGBA, Outline

log = get_logger("foxglove.camera")


def make_tag_detector(family: str = "tag36h11") -> TagDetector | None:
    """A function Image -> detected tags, or None (logged) when OpenCV or libapriltag is
    missing: the bridge then draws no tag corners."""
    try:
        import cv2  # noqa: F401

        detector = AprilTagDetector(family, quad_decimate=2.0, max_hamming=1)
    except (ImportError, AprilTagLibraryError) as exc:
        log.warning("no AprilTag overlay: %s", exc)
        return None

    def detect(img: Image) -> list[TagDetection]:
        return detector.detect(image_pixels(img, gray=True))

    return detect


def _bgr(rgba: Sequence[float]) -> tuple[int, int, int]:
    return (round(255 * rgba[2]), round(255 * rgba[1]), round(255 * rgba[0]))


def snapshot_png(img: Image, outlines: Sequence[Outline], tags: Sequence[TagDetection],
                 caption: str = "") -> bytes:
    """``img`` with the outlines (their colours, named in a legend at the top left), the tag
    corners (corner 0 dotted, the id at the centre) and a caption on a dark strip, as PNG."""
    import cv2

    frame = np.ascontiguousarray(image_pixels(img, gray=False))
    font = cv2.FONT_HERSHEY_SIMPLEX
    for o in outlines:
        if len(o.points_px) < 3:
            continue
        pts = np.round(o.points_px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(frame, [pts], True, _bgr(o.rgba), 2, cv2.LINE_AA)
    for t in tags:
        pts = np.round(t.corners_px).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(frame, [pts], True, _bgr(TAG_RGBA), 1, cv2.LINE_AA)
        cv2.circle(frame, (int(pts[0, 0, 0]), int(pts[0, 0, 1])), 3, _bgr(TAG_RGBA), -1)
        c = t.center_px
        cv2.putText(frame, str(t.tag_id), (int(c[0]) - 4, int(c[1]) + 4), font, 0.4,
                    _bgr(TAG_RGBA), 1, cv2.LINE_AA)
    legend = [(o.label, o.rgba) for o in outlines if len(o.points_px) >= 3]
    if tags:
        legend.append(("AprilTag corners", TAG_RGBA))
    if legend:
        width = 28 + max(cv2.getTextSize(label, font, 0.45, 1)[0][0] for label, _ in legend)
        _shade(frame, 4, 4, 4 + width, 10 + 18 * len(legend))
        for i, (label, rgba) in enumerate(legend):
            y = 20 + 18 * i
            cv2.line(frame, (10, y - 4), (26, y - 4), _bgr(rgba), 2, cv2.LINE_AA)
            cv2.putText(frame, label, (30, y), font, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    if caption:
        h = frame.shape[0]
        _shade(frame, 0, h - 24, frame.shape[1], h)
        cv2.putText(frame, caption, (8, h - 8), font, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", frame, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise ValueError("the snapshot does not encode as PNG")
    return bytes(png.tobytes())


def _shade(frame: NDArray[np.uint8], x0: int, y0: int, x1: int, y1: int) -> None:
    """Darken the box ``[x0, x1) x [y0, y1)`` px of ``frame`` in place (text background)."""
    box = frame[max(0, y0):y1, max(0, x0):x1]
    box[...] = (box.astype(np.float32) * 0.35).astype(np.uint8)
