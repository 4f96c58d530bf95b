"""The fusion service's pure core: one estimator per run, fed messages in arrival order.

No Zenoh here (the service wraps it). What the core adds to
:class:`~graspstate.common.estimation.estimator.GraspEKF` is what a long-running process needs:

- **runs**: a :class:`~graspstate.common.messages.SceneInit` starts a run (models loaded by the
  ids it names, the estimator reset); the same SceneInit again (same stamp and content, e.g. a
  driver re-sending it for late joiners) changes nothing. Joint states while there is no run
  are kept (the last ``max_early``): those stamped at or after the next SceneInit's stamp are
  its run's first (a sample of one key may overtake one of another); the oldest beyond that are
  dropped and counted (``no_scene``).
- **cameras**: the CameraInfo of each camera over the last ``history_s``; a feature set is fused
  with its camera's info at or before the set's stamp (the camera may move in P).
- **feature sets ahead of the joints**: a set stamped after the newest joint state (the vision
  PC's clock ahead, the joint link slower) waits, up to ``pending_s``, until a joint state at or
  after its stamp arrives, and is then fused at its stamp; while its camera's infos come one per
  image, it also waits for the info of its stamp
  (:class:`~graspstate.common.vision.camera_infos.InfoPairing`). So every set is fused at its
  capture time with its own camera, whatever the arrival order, and the final estimates do not
  depend on process timing.
- **corrected estimates**: a set fused by rollback re-runs the later joint states; their new
  estimates come back flagged ``corrected``, for the service to re-publish.
- **final views**: a :class:`~graspstate.common.messages.ViewQuery` is answered once the view is
  final (:meth:`FusionCore.view_ready`): the joint states have reached the image's stamp and
  every feature set the query names (``after``: the asking stage's last set of each source it
  published) has been handled. The history at the stamp then holds every earlier set of those
  sources, as the offline evaluation's does when the image is processed, so a replay renders the
  same views whatever the timing.

Every ``on_*`` returns a :class:`Handled`: the estimates to publish and, if the input was not
used, the reason (the service counts it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contact_source import ContactSource
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.estimation.interim import Extrapolator
from graspstate.common.messages import (
    CameraInfo,
    EstimateView,
    FeatureSet,
    FeatureSetRef,
    GraspEstimate,
    JointState,
    SceneInit,
    ViewQuery,
)
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.models.registry import hand_named, object_named
from graspstate.common.vision.camera import PinholeCamera
from graspstate.common.vision.camera_infos import CameraInfos, InfoPairing
from graspstate.common.vision.pnp import PnpBaseline

ContactsFactory = Callable[[HandModel, ObjectModel, SceneInit], ContactSource]
HANDLED_KEPT = 256  # feature sets remembered per run for view queries (25 s of a 10 Hz camera)


@dataclass(slots=True)
class Handled:
    """What one input gave: estimates to publish (in order) and the rejection reason, if any."""

    estimates: list[GraspEstimate] = field(default_factory=list)
    rejected: str | None = None


@dataclass(slots=True)
class _Run:
    scene: SceneInit
    hand: HandModel
    obj: ObjectModel
    filter: GraspEKF | PnpBaseline
    newest_js_ns: int | None = None
    # (source, camera, stamp) of the feature sets handled in this run (fused or turned away,
    # not waiting), the newest HANDLED_KEPT
    handled_sets: deque[tuple[str, str, int]] = field(
        default_factory=lambda: deque(maxlen=HANDLED_KEPT))


class FusionCore:
    """The estimator of ``mode`` with ``config``; ``contacts(hand, obj, scene)`` makes the
    contact source of each run (None: computed in this process); ``contact_messages``: which
    estimates list their contacts (:class:`GraspEKF`; default those of fusion steps)."""

    def __init__(self, mode: Mode | str, config: EkfConfig | None = None,
                 contacts: ContactsFactory | None = None, *, pending_s: float = 1.0,
                 max_pending: int = 64,
                 contact_messages: bool | Literal["fused"] = "fused") -> None:
        self.mode = Mode.parse(mode) if isinstance(mode, str) else mode
        self.config = config or EkfConfig()
        self._contacts = contacts
        self.pending_s, self.max_pending = pending_s, max_pending
        self.contact_messages = contact_messages
        self.run: _Run | None = None
        self._cameras = CameraInfos(self.config.history_s)
        self._pairing = InfoPairing()
        self._pending: list[FeatureSet] = []
        self.max_early = 400  # joint states kept while there is no run (2 s at 200 Hz)
        self._early: deque[JointState] = deque(maxlen=self.max_early)
        self.runs = 0

    # --- inputs -----------------------------------------------------------------------------
    def on_scene(self, scene: SceneInit) -> Handled:
        """Start a run (or keep the current one if ``scene`` is the same SceneInit)."""
        if self.run is not None and same_scene(self.run.scene, scene):
            return Handled()
        try:
            hand, obj = hand_named(scene.hand_model), object_named(scene.object_model)
        except (OSError, ValueError) as exc:
            self.run = None
            return Handled(rejected=f"models: {exc}")
        if list(scene.joint_names) != list(hand.joint_names):
            self.run = None
            return Handled(rejected=f"SceneInit joint names do not match hand {scene.hand_model}")
        filt: GraspEKF | PnpBaseline
        if self.mode is Mode.VISION_PNP:
            filt = PnpBaseline(scene, hand.nq)
        else:
            source = None if self._contacts is None else self._contacts(hand, obj, scene)
            filt = GraspEKF(hand, obj, scene, self.mode, self.config, contacts=source,
                            contact_messages=self.contact_messages)
        self.run = _Run(scene, hand, obj, filt)
        self._pairing.reset()  # the new run's camera may pair its infos otherwise
        # An info or a feature set of the new run may have overtaken its SceneInit.
        self._cameras.keep_since(scene.stamp_ns)
        self._pending = [fs for fs in self._pending if fs.stamp_ns >= scene.stamp_ns]
        self.runs += 1
        early, self._early = [js for js in self._early if js.stamp_ns >= scene.stamp_ns], deque(
            maxlen=self.max_early)
        out = Handled()
        for js in early:  # joint states of this run that came before its SceneInit
            out.estimates += self.on_joint_state(js).estimates
        return out

    def on_joint_state(self, js: JointState) -> Handled:
        """Step the filter; the estimate at ``js``'s stamp, then what waiting sets gave."""
        run = self.run
        if run is None:
            # Before any SceneInit (or overtaking it: a sample of one key may overtake one of
            # another): kept for the run that starts at or before its stamp, the oldest dropped
            # (and counted) first.
            dropped = len(self._early) == self._early.maxlen
            self._early.append(js)
            return Handled(rejected="no_scene" if dropped else None)
        before = run.filter.stats
        dup, ooo, names = before.duplicate, before.out_of_order, before.bad_names
        est = run.filter.step(js)
        if est is None:
            s = run.filter.stats
            reason = ("duplicate" if s.duplicate > dup else "out_of_order" if s.out_of_order > ooo
                      else "bad_names" if s.bad_names > names else "rejected")
            return Handled(rejected=reason)
        run.newest_js_ns = js.stamp_ns
        out = Handled([est])
        out.estimates += self._fuse_due()
        return out

    def _waits(self, fs: FeatureSet) -> bool:
        """Whether ``fs`` must wait: stamped after the newest joint state, or its camera's own
        info (camera_infos.InfoPairing) not here yet."""
        assert self.run is not None
        newest = self.run.newest_js_ns
        return (newest is None or fs.stamp_ns > newest
                or self._pairing.wait(self._cameras, fs.camera, fs.stamp_ns, newest))

    def _fuse_due(self) -> list[GraspEstimate]:
        """Fuse the waiting sets that need not wait any more, in stamp order; their estimates."""
        due = [fs for fs in self._pending if not self._waits(fs)]
        if not due:
            return []
        self._pending = [fs for fs in self._pending if fs not in due]
        out: list[GraspEstimate] = []
        for fs in sorted(due, key=lambda f: f.stamp_ns):
            out += self._fuse(fs).estimates
        return out

    def on_camera_info(self, camera_id: str, info: CameraInfo) -> Handled:
        """Keep ``info`` for ``camera_id`` (the image key without its last chunk); what the sets
        that waited for it gave."""
        if self._cameras.add(camera_id, info):
            self._pairing.info(camera_id, info.stamp_ns)
            return Handled(self._fuse_due() if self.run is not None else [])
        if info == self._cameras.newest(camera_id):
            return Handled()
        return Handled(rejected="camera_info_out_of_order")

    def on_features(self, fs: FeatureSet) -> Handled:
        """Fuse ``fs`` at its stamp now, or hold it until the joints reach its stamp and its
        camera's info for that stamp is here."""
        run = self.run
        if run is None:
            return Handled(rejected="no_scene")
        if fs.source not in self.mode.feature_sources:
            run.handled_sets.append((fs.source, fs.camera, fs.stamp_ns))
            return Handled(rejected="source_not_fused")
        if self._waits(fs):
            ahead = run.newest_js_ns is not None and (
                fs.stamp_ns - run.newest_js_ns > self.pending_s * 1e9)
            if ahead or len(self._pending) >= self.max_pending:
                run.handled_sets.append((fs.source, fs.camera, fs.stamp_ns))
                return Handled(rejected="future")
            self._pending.append(fs)
            return Handled()
        return self._fuse(fs)

    def _fuse(self, fs: FeatureSet) -> Handled:
        assert self.run is not None
        self.run.handled_sets.append((fs.source, fs.camera, fs.stamp_ns))
        camera = self.camera_for(fs.camera, fs.stamp_ns)
        if camera is None:
            return Handled(rejected="no_camera_info")
        self._pairing.used(self._cameras, fs.camera, fs.stamp_ns)
        corrected: list[GraspEstimate] = []
        filt = self.run.filter
        if isinstance(filt, GraspEKF):
            outcome = filt.fuse_features(camera, fs, corrected)
        else:
            outcome = filt.fuse_features(camera, fs)
        if outcome.status in ("too_old", "future", "before_start"):
            return Handled(corrected, rejected=outcome.status)
        return Handled(corrected)

    # --- interim estimates ------------------------------------------------------------------
    def fusion_due(self, js: JointState) -> bool:
        """Whether stepping ``js`` would run a fusion step (contact queries, an update)."""
        run = self.run
        return (run is not None and isinstance(run.filter, GraspEKF)
                and run.filter.fusion_due(js.stamp_ns))

    def extrapolator(self) -> Extrapolator:
        """Interim estimates for the joint states that arrive while a fusion step runs
        (:mod:`graspstate.common.estimation.interim`); only when :meth:`fusion_due`."""
        assert self.run is not None and isinstance(self.run.filter, GraspEKF)
        return self.run.filter.extrapolator()

    # --- reads ------------------------------------------------------------------------------
    def camera_for(self, camera_id: str, stamp_ns: int) -> PinholeCamera | None:
        """The camera ``camera_id`` (``""``: the only one) at ``stamp_ns``."""
        return self._cameras.camera(camera_id, stamp_ns)

    def view_ready(self, query: ViewQuery) -> bool:
        """Whether the view for ``query`` is final (module docstring): no run, or a stamp before
        it (the answer is "not found" either way), or the joint states at or past
        ``query.stamp_ns`` and every set of ``query.after`` of a source this mode fuses handled
        (or older than the history, where it could not change the view any more)."""
        run = self.run
        if run is None or not isinstance(run.filter, GraspEKF):
            return True
        if query.stamp_ns < run.scene.stamp_ns:
            return True  # of an earlier run (its answer: not found)
        if run.newest_js_ns is None or run.newest_js_ns < query.stamp_ns:
            return False
        oldest = run.newest_js_ns - round(self.config.history_s * 1e9)
        return all(_handled(run, ref) or ref.stamp_ns < oldest for ref in query.after
                   if ref.source in self.mode.feature_sources)

    def view(self, query: ViewQuery) -> EstimateView:
        """What to render for an image captured at ``query.stamp_ns``."""
        run = self.run
        view = (run.filter.view_at(query.stamp_ns)
                if run is not None and isinstance(run.filter, GraspEKF) else None)
        if view is None:
            return EstimateView(stamp_ns=query.stamp_ns, seq=query.seq, mode=self.mode.value,
                                found=False)
        X_PO, q_rad = view
        return EstimateView(stamp_ns=query.stamp_ns, seq=query.seq, mode=self.mode.value,
                            found=True, X_PO=X_PO.ravel().tolist(), q_rad=q_rad.tolist())

    @property
    def pending(self) -> int:
        """Feature sets waiting for the joints to reach their stamp."""
        return len(self._pending)


def _handled(run: _Run, ref: FeatureSetRef) -> bool:
    return (ref.source, ref.camera, ref.stamp_ns) in run.handled_sets


def same_scene(a: SceneInit, b: SceneInit) -> bool:
    """Whether two SceneInit messages describe the same run (all fields but ``seq``)."""
    return msgspec.structs.replace(a, seq=0) == msgspec.structs.replace(b, seq=0)
