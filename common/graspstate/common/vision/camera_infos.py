"""The CameraInfo history of each camera, for pairing an image or a feature set with the camera
as it was at its capture stamp (the camera may move in the palm frame P).

Camera ids are image keys without their last chunk (``graspstate/camera``). Infos older than
``history_s`` behind the newest of their camera are forgotten (the last one before the horizon is
kept, so that a stamp inside the history always finds one).

A driver may publish one info per image, at the image's stamp (a moving camera), on another key:
the image may then arrive before its info. :class:`InfoPairing` tells a consumer when to wait
for it, so that each image (or feature set) is paired with its own info whatever the timing.
"""

from __future__ import annotations

from collections import deque

from graspstate.common.messages import CameraInfo
from graspstate.common.vision.camera import PinholeCamera


class CameraInfos:
    """Per camera, the infos of the last ``history_s`` seconds, in stamp order."""

    def __init__(self, history_s: float = 2.0, restart_s: float = 1.0) -> None:
        self.history_s = history_s
        self.restart_s = restart_s  # a stamp this far back is a new clock, not a late sample
        self._infos: dict[str, deque[CameraInfo]] = {}

    def __len__(self) -> int:
        return len(self._infos)

    def add(self, camera_id: str, info: CameraInfo) -> bool:
        """Keep ``info``; False (nothing kept) when it is not newer than the camera's newest.
        An info more than ``restart_s`` older than the newest starts the camera's history again
        (its clock restarted, e.g. the next recording of a replay), rather than being rejected
        as out of order."""
        infos = self._infos.setdefault(camera_id, deque())
        if infos and info.stamp_ns <= infos[-1].stamp_ns:
            if infos[-1].stamp_ns - info.stamp_ns <= self.restart_s * 1e9:
                return False
            infos.clear()
        infos.append(info)
        horizon = info.stamp_ns - round(self.history_s * 1e9)
        while len(infos) > 1 and infos[1].stamp_ns <= horizon:
            infos.popleft()
        return True

    def newest(self, camera_id: str) -> CameraInfo | None:
        infos = self._infos.get(camera_id)
        return infos[-1] if infos else None

    def has_stamp(self, camera_id: str, stamp_ns: int) -> bool:
        """Whether an info of ``camera_id`` is stamped exactly ``stamp_ns``."""
        return any(info.stamp_ns == stamp_ns for info in self._infos.get(camera_id, ()))

    def settled(self, camera_id: str, stamp_ns: int) -> bool:
        """Whether an info at or after ``stamp_ns`` has arrived: the info in force at the stamp
        cannot change any more."""
        newest = self.newest(camera_id)
        return newest is not None and newest.stamp_ns >= stamp_ns

    def camera(self, camera_id: str, stamp_ns: int) -> PinholeCamera | None:
        """The camera ``camera_id`` (``""``: the only one) as its latest info at or before
        ``stamp_ns`` describes it; None without such an info."""
        if not camera_id and len(self._infos) == 1:
            camera_id = next(iter(self._infos))
        best = None
        for info in self._infos.get(camera_id, ()):
            if info.stamp_ns > stamp_ns:
                break
            best = info
        return None if best is None else PinholeCamera.from_info(camera_id, best)

    def keep_since(self, stamp_ns: int) -> None:
        """Forget the infos stamped before ``stamp_ns`` (a new run starts there; an info of the
        new run may have arrived before its SceneInit)."""
        kept = {c: deque(i for i in q if i.stamp_ns >= stamp_ns) for c, q in self._infos.items()}
        self._infos = {c: q for c, q in kept.items() if q}


class InfoPairing:
    """Per camera, whether its infos come one per image at the image's stamp. While they do, an
    item (image or feature set) stamped after the camera's newest info waits for an info at or
    after its stamp (:meth:`wait`), at most ``max_wait_s`` of the consumer's own clock (its newest
    joint state, or image); then it goes on with the latest info before it.

    Learned both ways: an item that found an info at its very stamp, or an info that arrives
    stamped as an item seen shortly before (a driver that sends the image first), makes the
    camera paired; an item that went on without one (the info published once or rarely, or
    lost) makes it unpaired. So a driver whose infos come once, or rarely, costs at most one
    bounded wait per info, and the first items of a camera do not wait."""

    def __init__(self, max_wait_s: float = 0.5, remembered: int = 8) -> None:
        self.max_wait_ns = round(max_wait_s * 1e9)
        self._paired: dict[str, bool] = {}
        self._seen: dict[str, deque[int]] = {}  # the last item stamps of each camera
        self._remembered = remembered

    def wait(self, infos: CameraInfos, camera_id: str, stamp_ns: int, now_ns: int) -> bool:
        """Whether the item at ``stamp_ns`` should wait for its camera's info, the consumer's
        clock at ``now_ns`` (ns, the same clock as the stamps)."""
        seen = self._seen.setdefault(camera_id, deque(maxlen=self._remembered))
        if stamp_ns not in seen:
            seen.append(stamp_ns)
        return (self._paired.get(camera_id, False) and not infos.settled(camera_id, stamp_ns)
                and now_ns - stamp_ns < self.max_wait_ns)

    def info(self, camera_id: str, info_stamp_ns: int) -> None:
        """An info of ``camera_id`` arrived: stamped as a recent item, the camera is paired."""
        if info_stamp_ns in self._seen.get(camera_id, ()):
            self._paired[camera_id] = True

    def used(self, infos: CameraInfos, camera_id: str, stamp_ns: int) -> None:
        """The item at ``stamp_ns`` was paired with the camera's info in force then."""
        self._paired[camera_id] = infos.has_stamp(camera_id, stamp_ns)

    def reset(self) -> None:
        """A new run: nothing learned."""
        self._paired.clear()
        self._seen.clear()
