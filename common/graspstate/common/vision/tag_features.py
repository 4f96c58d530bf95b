"""AprilTag features: detections in an image matched to the tags of the object model.

AprilTag features (Pfanne et al., Sec. III-C, with markers in place of natural features): every
detected tag whose family and id the object model defines gives four features, its corners:
the detected corner pixels ``p`` (OpenCV pixel convention) paired with the same corners in the
object frame O (``TagDefinition.corners_O``, libapriltag's corner order on both sides). A
detection is kept only if it decoded cleanly enough (``max_hamming`` bit errors, a
``decision_margin`` above ``min_margin``) and its quad is not degenerate in the image (a tag
seen edge-on has corners that the pixel noise dominates).

Features carry the image's capture stamp, never the processing time: the estimator fuses them at
that stamp (its delayed-measurement handling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from graspstate.common.messages import FeatureSet, Image
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.apriltag import AprilTagDetector, TagDetection
from graspstate.common.vision.feature_config import TagFeatureConfig
from graspstate.common.vision.pixels import image_pixels

F64 = NDArray[np.float64]
DEFAULT_CONFIG = TagFeatureConfig()  # frozen: safe as a shared default


@dataclass(frozen=True)
class TagFeatures:
    """Features of one image: pixels (n, 2), object points (n, 3, m in O), and per feature the
    tag id it came from (n,)."""

    pixels_px: F64
    points_O: F64
    tag_ids: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.tag_ids)

    def to_message(self, stamp_ns: int, sigma_px: float, seq: int = 0) -> FeatureSet:
        return FeatureSet(stamp_ns=stamp_ns, seq=seq, source="apriltag",
                          pixels_px=[float(v) for v in self.pixels_px.ravel()],
                          points_O=[float(v) for v in self.points_O.ravel()], sigma_px=sigma_px)


def _quad_area(corners_px: F64) -> float:
    x, y = corners_px[:, 0], corners_px[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def features_from_detections(detections: list[TagDetection], obj: ObjectModel,
                             config: TagFeatureConfig = DEFAULT_CONFIG) -> TagFeatures:
    """Match detections to the object's tags (module docstring); unknown ids are skipped."""
    known = {(t.family, t.tag_id): t for t in obj.tags}
    pixels, points, ids = [], [], []
    for det in detections:
        tag = known.get((det.family, det.tag_id))
        if tag is None or det.hamming > config.max_hamming:
            continue
        if det.decision_margin < config.min_margin:
            continue
        if _quad_area(det.corners_px) < config.min_quad_area_px:
            continue
        pixels.append(det.corners_px)
        points.append(tag.corners_O)
        ids += [det.tag_id] * 4
    if not pixels:
        return TagFeatures(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    return TagFeatures(np.vstack(pixels), np.vstack(points), np.asarray(ids, dtype=np.int64))


class TagFeatureExtractor:
    """Image -> AprilTag features for one object (one detector per family the object uses)."""

    def __init__(self, obj: ObjectModel, config: TagFeatureConfig = DEFAULT_CONFIG) -> None:
        self.obj = obj
        self.config = config
        families = sorted({t.family for t in obj.tags})
        self._detectors = {f: AprilTagDetector(f, quad_decimate=config.quad_decimate,
                                               max_hamming=max(config.max_hamming, 0))
                           for f in families}

    def close(self) -> None:
        for d in self._detectors.values():
            d.close()

    def features(self, image: Image) -> TagFeatures:
        gray = image_pixels(image, gray=True)
        detections = [d for det in self._detectors.values() for d in det.detect(gray)]
        return features_from_detections(detections, self.obj, self.config)
