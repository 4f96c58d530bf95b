"""The vision service's pure core: feature sets from camera images, stamped at capture.

No Zenoh here (the service wraps it). Per run (a SceneInit names the object and hand):

- ``apriltag``: the tag corners of the object's tags
  (:class:`~graspstate.common.vision.tag_features.TagFeatureExtractor`), independent of the
  estimate;
- ``extracted``: contour features matched against a view rendered at the estimate for the
  image's capture time (:class:`~graspstate.common.vision.recorded_features.ContourFeatureSource`);
  ``view(stamp_ns, after)`` gives that estimate (the service asks fusion for it), ``after``
  naming the last set of each source published in this run (:class:`FeatureSetRef`): fusion
  answers once it has them, so the view holds every earlier set, whatever the timing.

:meth:`VisionCore.on_image` returns the sets of one image, in source order, with
``FeatureSet.camera`` set to the camera id (the image key without its last chunk); an image
that gives no feature gives no set (as offline evaluation does).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import msgspec
import numpy as np
from numpy.typing import NDArray

from graspstate.common.log import get_logger
from graspstate.common.messages import CameraInfo, FeatureSet, FeatureSetRef, Image, SceneInit
from graspstate.common.models.registry import hand_named, object_named
from graspstate.common.vision.camera import PinholeCamera
from graspstate.common.vision.camera_infos import CameraInfos, InfoPairing
from graspstate.common.vision.feature_config import ContourFeatureConfig
from graspstate.common.vision.pixels import image_pixels
from graspstate.common.vision.recorded_features import ContourFeatureSource, TimedImage
from graspstate.common.vision.tag_features import TagFeatureConfig, TagFeatureExtractor

F64 = NDArray[np.float64]
log = get_logger("vision.core")
ViewFn = Callable[[int, list[FeatureSetRef]], "tuple[F64, F64] | None"]
SOURCES = ("apriltag", "extracted")


def parse_sources(text: str) -> tuple[str, ...]:
    """``apriltag,extracted`` -> the sources; ``ValueError`` naming an unknown one."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in SOURCES]
    if bad or not names:
        raise ValueError(f"--sources {text!r}: expected a comma-separated subset of {SOURCES}")
    return names


@dataclass
class _View:
    """Adapts a view function to ContourFeatureSource's ``view_at``."""

    fn: ViewFn
    after: list[FeatureSetRef]

    def view_at(self, stamp_ns: int) -> tuple[F64, F64] | None:
        return self.fn(stamp_ns, self.after)


class VisionCore:
    """Features of ``sources``; ``view`` is needed for ``extracted``."""

    def __init__(self, sources: tuple[str, ...], view: ViewFn | None = None,
                 tag_config: TagFeatureConfig | None = None, history_s: float = 2.0,
                 contour_config: ContourFeatureConfig | None = None) -> None:
        if "extracted" in sources and view is None:
            raise ValueError("extracted features need the estimate's view (a view function)")
        self.sources, self._view = sources, view
        self.tag_config = tag_config or TagFeatureConfig()
        self.contour_config = contour_config or ContourFeatureConfig()
        self.history_s = history_s
        self.scene: SceneInit | None = None
        self._tags: TagFeatureExtractor | None = None
        self._contours: ContourFeatureSource | None = None
        self._infos = CameraInfos(history_s)
        self._pairing = InfoPairing()
        self._newest_image: dict[str, int] = {}  # camera -> its newest image stamp (ns)
        self.max_waiting = 30
        self._waiting: deque[tuple[str, Image]] = deque(maxlen=self.max_waiting)
        self._seq = 0
        self._published: dict[str, FeatureSetRef] = {}  # source -> its last set of this run

    def close(self) -> None:
        if self._tags is not None:
            self._tags.close()
        if self._contours is not None:
            self._contours.close()
        self._tags = self._contours = None

    def on_scene(self, scene: SceneInit) -> str | None:
        """Start a run for ``scene`` (nothing if it is the current one); a reason if rejected."""
        if self.scene is not None and (msgspec.structs.replace(self.scene, seq=0)
                                       == msgspec.structs.replace(scene, seq=0)):
            return None
        self.close()
        self.scene = None
        self._published = {}
        self._pairing.reset()
        self._newest_image = {}
        try:
            obj = object_named(scene.object_model)
            hand = hand_named(scene.hand_model) if "extracted" in self.sources else None
        except (OSError, ValueError) as exc:
            return f"models: {exc}"
        if "apriltag" in self.sources:
            self._tags = TagFeatureExtractor(obj, self.tag_config)
        if hand is not None:
            self._contours = ContourFeatureSource(hand, obj, self.contour_config)
        self.scene = scene
        self._infos.keep_since(scene.stamp_ns)  # an info may have overtaken its SceneInit
        self._waiting = deque(((c, im) for c, im in self._waiting
                               if im.stamp_ns >= scene.stamp_ns), maxlen=self.max_waiting)
        return None

    def on_camera_info(self, camera_id: str, info: CameraInfo) -> Iterator[FeatureSet]:
        """Keep ``info``; the sets of the images that were waiting for it (as :meth:`retry`)."""
        if not self._infos.add(camera_id, info):
            return iter(())
        self._pairing.info(camera_id, info.stamp_ns)
        return self.retry()

    def saw_image(self, camera_id: str, stamp_ns: int) -> None:
        """An image of ``camera_id`` stamped ``stamp_ns`` arrived: the clock an image waiting for
        its info is measured on (camera_infos.InfoPairing). Call :meth:`retry` next, then
        :meth:`on_image`."""
        self._newest_image[camera_id] = max(stamp_ns, self._newest_image.get(camera_id, stamp_ns))

    def retry(self) -> Iterator[FeatureSet]:
        """Process the waiting images that can be processed now (oldest first), lazily: the
        caller publishes an image's sets before the next image is processed, whose view query
        names them (module docstring)."""
        waiting, self._waiting = deque(self._waiting), deque(maxlen=self.max_waiting)
        try:
            while waiting:
                camera_id, image = waiting.popleft()
                sets, reason = self.on_image(camera_id, image)
                yield from sets
                if reason is not None:
                    log.debug("image %d of %s: %s", image.stamp_ns, camera_id, reason)
        finally:  # stopped early (an error, a caller that stopped iterating): keep the rest
            self._waiting.extend(waiting)

    def camera(self, camera_id: str, stamp_ns: int) -> PinholeCamera | None:
        """The camera as its latest info at or before ``stamp_ns`` describes it."""
        return self._infos.camera(camera_id, stamp_ns)

    def on_image(self, camera_id: str, image: Image) -> tuple[list[FeatureSet], str | None]:
        """The feature sets of ``image`` and, if it could not be used, why. An image that comes
        before its run's SceneInit or its camera's info (samples of different keys may arrive in
        another order than they were sent), or, while the camera's infos come one per image,
        before its own info (camera_infos.InfoPairing), waits for them: up to ``max_waiting``
        images, the oldest dropped first (``no_scene``, ``no_camera_info``)."""
        camera = None if self.scene is None else self.camera(camera_id, image.stamp_ns)
        self.saw_image(camera_id, image.stamp_ns)
        if camera is not None and self._pairing.wait(self._infos, camera_id, image.stamp_ns,
                                                     self._newest_image[camera_id]):
            camera = None  # its own info is on its way (camera_infos.InfoPairing)
        if camera is None:
            dropped = len(self._waiting) == self._waiting.maxlen
            self._waiting.append((camera_id, image))
            if dropped:
                return [], "no_scene" if self.scene is None else "no_camera_info"
            return [], None
        self._pairing.used(self._infos, camera_id, image.stamp_ns)
        self._seq += 1
        out: list[FeatureSet] = []
        if self._tags is not None:
            found = self._tags.features(image)
            if len(found):
                fs = found.to_message(image.stamp_ns, self.tag_config.sigma_px, seq=self._seq)
                out.append(msgspec.structs.replace(fs, camera=camera_id))
        if self._contours is not None:
            assert self._view is not None
            item = TimedImage(image.stamp_ns, camera, image.stamp_ns,
                              image_pixels(image, gray=True))
            made = self._contours.features(_View(self._view, list(self._published.values())),
                                           item)
            if made is not None:
                out.append(msgspec.structs.replace(made, seq=self._seq, camera=camera_id))
        # the caller publishes every set returned, in this order
        self._published.update((fs.source, FeatureSetRef(fs.source, fs.camera, fs.stamp_ns))
                               for fs in out)
        return out, None
