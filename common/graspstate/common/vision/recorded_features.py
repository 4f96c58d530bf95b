"""Feature sets from a recording's camera images, with the arrival time a pipeline would give them.

AprilTag features do not depend on the estimate: offline evaluation detects them in every image
of a recording first (once, for all modes) and hands each set to the estimator when it would
have arrived live: ``arrival = capture stamp + latency``. Extracted features do depend on it (the
virtual view is rendered at the estimate for the image's capture time,
:meth:`~graspstate.common.estimation.estimator.GraspEKF.view_at`): their images are handed over
at arrival and :class:`ContourFeatureSource` makes the set then, per filter. The estimator fuses
every set at its capture stamp, rolling back when joint states after that stamp were fused
already (its delayed-measurement handling), so this code path runs in every evaluation,
deterministically.

Cameras: every ``.../camera/image`` channel (``Image``) with its sibling ``.../camera/info``
(``CameraInfo``, the latest one at or before each image); the camera id is the image key without
its last chunk (``graspstate/camera``). Needs OpenCV and libapriltag (``vision`` extra).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from graspstate.common.messages import CameraInfo, FeatureSet, Image
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingReader
from graspstate.common.vision.camera import PinholeCamera
from graspstate.common.vision.contour_features import ContourFeatureConfig, extract_features
from graspstate.common.vision.render import SceneRenderer
from graspstate.common.vision.tag_features import TagFeatureConfig, TagFeatureExtractor


@dataclass(frozen=True, slots=True)
class TimedFeatureSet:
    """One image's features: when they arrive (ns, on the sensor clock), the camera, the set."""

    arrival_ns: int
    camera: PinholeCamera
    features: FeatureSet


@dataclass(slots=True)
class FeatureExtraction:
    """The feature sets of a recording (capture order) and what extracting them took."""

    sets: list[TimedFeatureSet]
    images: int = 0  # images read
    empty: int = 0  # images that gave no feature
    seconds_per_image: list[float] = field(default_factory=list)  # wall time per image (s)

    def median_ms(self) -> float:
        return float(np.median(self.seconds_per_image) * 1e3) if self.seconds_per_image else 0.0


def camera_id_of(image_key: str) -> str:
    """``graspstate/camera/image`` -> ``graspstate/camera`` (module docstring)."""
    return image_key.rsplit("/", 1)[0]


def _images_with_info(reader: RecordingReader, end_ns: int | None,
                      ) -> Iterator[tuple[str, Image, CameraInfo]]:
    keys = [c.key for c in reader.channels()]
    image_keys = [k for k in keys if k.endswith("camera/image")]
    info_keys = {k: k[: -len("image")] + "info" for k in image_keys}
    latest: dict[str, CameraInfo] = {}
    wanted = image_keys + [k for k in info_keys.values() if k in keys]
    for rec in reader.messages(keys=wanted, end_ns=end_ns):
        msg = rec.message
        if isinstance(msg, CameraInfo):
            latest[rec.key] = msg
        elif isinstance(msg, Image):
            info = latest.get(info_keys[rec.key])
            if info is not None:
                yield camera_id_of(rec.key), msg, info


def tag_feature_sets(path: Path | str, obj: ObjectModel, latency_ns: int, *,
                     end_ns: int | None = None,
                     config: TagFeatureConfig | None = None) -> FeatureExtraction:
    """AprilTag feature sets of every camera image in ``path`` up to ``end_ns`` (images before
    their first CameraInfo are skipped), each arriving ``latency_ns`` after its capture."""
    config = config or TagFeatureConfig()
    out = FeatureExtraction([])
    extractor = TagFeatureExtractor(obj, config)
    try:
        with RecordingReader(path) as reader:
            for cam_id, image, info in _images_with_info(reader, end_ns):
                out.images += 1
                t0 = time.perf_counter()
                found = extractor.features(image)
                out.seconds_per_image.append(time.perf_counter() - t0)
                if not len(found):
                    out.empty += 1
                    continue
                camera = PinholeCamera.from_info(cam_id, info)
                out.sets.append(TimedFeatureSet(
                    image.stamp_ns + latency_ns, camera,
                    found.to_message(image.stamp_ns, config.sigma_px, seq=out.images)))
    finally:
        extractor.close()
    return out


_CACHE: dict[tuple[str, str, int, int | None, TagFeatureConfig], FeatureExtraction] = {}


def cached_tag_feature_sets(path: Path | str, obj: ObjectModel, latency_ns: int,
                            end_ns: int | None = None,
                            config: TagFeatureConfig | None = None) -> FeatureExtraction:
    """:func:`tag_feature_sets`, kept per process for the last few recordings and configs (a
    Monte Carlo evaluates the same recording many times; detection is the expensive part, the
    same for every draw)."""
    config = config or TagFeatureConfig()
    key = (str(Path(path).resolve()), str(obj.directory), latency_ns, end_ns, config)
    if key not in _CACHE:
        while len(_CACHE) >= 4:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = tag_feature_sets(path, obj, latency_ns, end_ns=end_ns, config=config)
    return _CACHE[key]


@dataclass(frozen=True, slots=True)
class TimedImage:
    """One camera image, decoded to grey (H, W) uint8, with when it arrives (ns) and its camera."""

    arrival_ns: int
    camera: PinholeCamera
    stamp_ns: int
    gray: NDArray[np.uint8]


def recorded_images(path: Path | str, latency_ns: int, end_ns: int | None = None,
                    ) -> list[TimedImage]:
    """Every camera image of ``path`` up to ``end_ns`` (after its first CameraInfo), decoded,
    each arriving ``latency_ns`` after its capture."""
    from graspstate.common.vision.pixels import image_pixels

    with RecordingReader(path) as reader:
        return [TimedImage(image.stamp_ns + latency_ns, PinholeCamera.from_info(cam_id, info),
                           image.stamp_ns, image_pixels(image, gray=True))
                for cam_id, image, info in _images_with_info(reader, end_ns)]


class ViewSource(Protocol):
    """What a vision stage asks the estimator: the estimate to render an image's view at."""

    def view_at(self, stamp_ns: int) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        ...


@dataclass
class ContourFeatureSource:
    """Extracted feature sets (:mod:`graspstate.common.vision.contour_features`) of images, each
    against the view of the estimate at its capture time; counts what it made."""

    hand: HandModel
    obj: ObjectModel
    config: ContourFeatureConfig = field(default_factory=ContourFeatureConfig)
    images: int = 0
    empty: int = 0  # images that gave no feature set (too few matches, no estimate)
    seconds_per_image: list[float] = field(default_factory=list)
    _renderers: dict[tuple[int, int], SceneRenderer] = field(default_factory=dict)

    def features(self, estimator: ViewSource, item: TimedImage) -> FeatureSet | None:
        """The feature set of ``item`` for ``estimator``'s estimate, or None."""
        self.images += 1
        view_at = estimator.view_at(item.stamp_ns)
        if view_at is None:
            self.empty += 1
            return None
        X_PO, q_rad = view_at
        t0 = time.perf_counter()
        cam = item.camera
        size = (cam.width, cam.height)
        if size not in self._renderers:
            self._renderers[size] = SceneRenderer(self.hand, self.obj, *size)
        view = self._renderers[size].render(cam, X_PO, q_rad)
        found = extract_features(item.gray, view, cam, X_PO, self.config, self.obj)
        self.seconds_per_image.append(time.perf_counter() - t0)
        if not len(found):
            self.empty += 1
            return None
        return FeatureSet(stamp_ns=item.stamp_ns, seq=self.images, source="extracted",
                          pixels_px=found.pixels_px.ravel().tolist(),
                          points_O=found.points_O.ravel().tolist(), sigma_px=self.config.sigma_px)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
