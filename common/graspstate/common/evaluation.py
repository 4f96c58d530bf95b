"""Offline evaluation: run estimator modes over a recording and score them against ground truth.

One pass over the recording in time order (no Zenoh, no clock: the in-process core of
``graspstate eval``): each :class:`~graspstate.common.messages.JointState` steps one
:class:`~graspstate.common.estimation.estimator.GraspEKF` per mode, each
:class:`~graspstate.common.messages.GroundTruth` is kept for scoring. The recording's
:class:`~graspstate.common.messages.SceneInit` names the models and gives the initial estimate.

Scores (:class:`ModeResult`): at each ground-truth stamp the estimate nearest in time (estimates
come at the joint rate, so at most half a joint period away) is compared with the true pose:
position error (mm) and rotation angle error (deg), at the last ground truth ("terminal", the
paper's Table I) and as RMS over all ground-truth samples. ``wall_s`` is the time spent in
``GraspEKF.step`` only (decoding not included); ``steps`` the estimates produced. ``series``
(:class:`ErrorSeries`) keeps the position and rotation errors at every scored stamp, for error
plots and Monte Carlo bands; it is not part of the JSON.

Symmetry-aware scores: every shipped object's frame puts z_O along its long axis (see each
``object.json``), which for the bottles and the pen is also their (near) rotational symmetry
axis. The rotation about that axis, and for the bottles the translation along it, are not
observable from the fingers (paper, Sec. IV-C). So beside the plain errors each result carries
``*_tilt_err_deg``: the angle between the true and the estimated z_O axes (the rotation error
with the part about the axis removed), and the terminal position error split into its component
along the true z_O axis (``terminal_pos_err_axial_mm``, absolute) and across it
(``terminal_pos_err_radial_mm``); ``axial^2 + radial^2 = pos^2``. They are computed for every
object; they mean "error modulo the symmetry" only for the (nearly) symmetric ones: ketchup
(oval section), water and pen (round). The brush and the shampoo bottle are not symmetric about
z_O, and their plain errors are the ones to read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.log import get_logger
from graspstate.common.messages import GraspEstimate, GroundTruth, JointState, Pose, SceneInit
from graspstate.common.models.hand import HandModel, resolve_hand_urdf
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingError, RecordingReader
from graspstate.common.vision.feature_config import FeatureConfigs
from graspstate.common.vision.pnp import PnpBaseline

F64 = NDArray[np.float64]
log = get_logger("evaluation")

DEFAULT_MODES: tuple[Mode, ...] = (Mode.RIGID, Mode.JOINTS, Mode.JOINTS_TORQUE)
# How late a feature set reaches the estimator after its image's capture, offline (ms): the
# AprilTag path takes 10 ms (median, `graspstate bench`) on the 2-core machine of the project;
# 40 ms leaves room for the image's transfer and a queue behind the previous image.
DEFAULT_VISION_LATENCY_MS = 40.0
# The same for extracted features: rendering the view and matching it (`graspstate bench`).
DEFAULT_FEATURE_LATENCY_MS = 150.0


def estimate_key(mode: Mode, namespace: str = "graspstate") -> str:
    """Key of a mode's estimates in an evaluation recording."""
    return f"{namespace}/eval/{mode.value}/estimate"


@dataclass(frozen=True, slots=True, eq=False)
class ErrorSeries:
    """One mode's errors over time at the scored ground-truth stamps (compact, for plots and
    Monte Carlo bands), float32 (k,) each: ``t_s`` seconds since the recording's start (its first
    joint state), ``pos_err_mm``, ``rot_err_deg``."""

    t_s: NDArray[np.float32]
    pos_err_mm: NDArray[np.float32]
    rot_err_deg: NDArray[np.float32]

    def __len__(self) -> int:
        return len(self.t_s)


EMPTY_SERIES = ErrorSeries(*(np.zeros(0, np.float32) for _ in range(3)))


@dataclass(frozen=True, slots=True)
class ModeResult:
    """Scores of one mode on one recording (mm, deg, counts, seconds)."""

    mode: str
    terminal_pos_err_mm: float
    terminal_rot_err_deg: float
    rms_pos_err_mm: float
    rms_rot_err_deg: float
    steps: int
    wall_s: float
    terminal_tilt_err_deg: float = math.nan  # angle between true and estimated z_O (deg)
    rms_tilt_err_deg: float = math.nan
    terminal_pos_err_axial_mm: float = math.nan  # |error . z_O true| (mm)
    terminal_pos_err_radial_mm: float = math.nan  # error across z_O (mm)
    initial_pos_err_mm: float = math.nan  # at the first scored ground truth
    initial_rot_err_deg: float = math.nan
    # Consistency of the 6-D pose covariance: NEES = delta^T P^-1 delta with the error in the
    # EKF's convention (X_true = retract(X_est, delta)), over the scored ground-truth stamps.
    mean_nees: float = math.nan
    coverage_95: float = math.nan  # share of stamps with NEES <= chi2_6(0.95): truth in 95 % set
    # camera modes: feature sets fused (0: vision did not contribute) and features gated out
    feature_sets: int = 0
    features_gated: int = 0
    # errors over time (not compared, not in the JSON: 2000 samples for 20 s of ground truth)
    series: ErrorSeries = field(default=EMPTY_SERIES, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready: floats rounded, NaN (nothing to score) as null; without ``series``."""
        return {f.name: json_value(getattr(self, f.name)) for f in fields(self)
                if f.name != "series"}


def json_value(v: Any) -> Any:
    """A score as JSON: floats rounded to 4 places, NaN (nothing to score) as null, tuples as
    lists of the same."""
    if isinstance(v, float):
        return None if math.isnan(v) else round(v, 4)
    if isinstance(v, tuple):
        return [json_value(x) for x in v]
    return v


@dataclass(frozen=True, slots=True)
class RecordingResult:
    """Every mode's scores on one recording; ``duration_s`` is the joint-state span."""

    recording: str
    scenario: str
    duration_s: float
    results: tuple[ModeResult, ...]

    def to_json(self) -> dict[str, Any]:
        return {"recording": self.recording, "scenario": self.scenario,
                "results": [r.to_json() for r in self.results]}


class Track:
    """Poses over time, appended in time order: stamps (ns), 4x4 poses and, for estimates, the
    6x6 pose covariances (the EKF's error state: position m, rotation vector rad, in P)."""

    def __init__(self) -> None:
        self._stamps: list[int] = []
        self._X: list[F64] = []
        self._cov: list[F64] = []

    def append(self, stamp_ns: int, X: F64, cov: F64 | None = None) -> None:
        self._stamps.append(stamp_ns)
        self._X.append(X)
        if cov is not None:
            self._cov.append(cov)

    @property
    def covariances(self) -> F64 | None:
        """(n, 6, 6), or None unless every pose came with one."""
        if not self._cov or len(self._cov) != len(self._X):
            return None
        return np.asarray(self._cov).reshape(-1, 6, 6)

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        return np.asarray(self._stamps, dtype=np.int64)

    @property
    def poses(self) -> F64:
        return np.asarray(self._X).reshape(-1, 4, 4)


def nearest_indices(stamps_ns: NDArray[np.int64], query_ns: NDArray[np.int64]) -> NDArray[np.intp]:
    """For each query stamp, the index of the nearest of ``stamps_ns`` (sorted, non-empty)."""
    hi = np.clip(np.searchsorted(stamps_ns, query_ns), 1, len(stamps_ns) - 1)
    lo = hi - 1
    if len(stamps_ns) == 1:
        return np.zeros(len(query_ns), dtype=np.intp)
    take_hi = np.abs(stamps_ns[hi] - query_ns) < np.abs(query_ns - stamps_ns[lo])
    return np.where(take_hi, hi, lo)


def axis_errors(X_true: F64, X_est: F64) -> tuple[F64, F64, F64]:
    """Symmetry-aware errors of pose pairs (k, 4, 4): the tilt (rad, angle between the z_O axes),
    and the position error (m) along and across the true z_O axis (both >= 0), each (k,)."""
    z_true, z_est = X_true[:, :3, 2], X_est[:, :3, 2]
    # atan2 of |cross| and dot: accurate at small angles, unlike arccos of the dot
    tilt = np.arctan2(np.linalg.norm(np.cross(z_true, z_est), axis=1),
                      np.einsum("ij,ij->i", z_true, z_est))
    err = X_est[:, :3, 3] - X_true[:, :3, 3]
    along = np.einsum("ij,ij->i", err, z_true)
    across = np.linalg.norm(err - along[:, None] * z_true, axis=1)
    return tilt, np.abs(along), across


def score(mode: str, estimates: Track, truth: Track, steps: int, wall_s: float,
          start_ns: int | None = None) -> ModeResult:
    """Errors of ``estimates`` at the ground-truth stamps from the first estimate on; the
    series' times count from ``start_ns`` (default: the first ground truth)."""
    nan = math.nan
    if len(estimates) == 0 or len(truth) == 0:
        return ModeResult(mode, nan, nan, nan, nan, steps, wall_s)
    t_e, t_g = estimates.stamps_ns, truth.stamps_ns
    keep = t_g >= t_e[0]  # before the first joint state there is no estimate to score
    if not keep.any():
        return ModeResult(mode, nan, nan, nan, nan, steps, wall_s)
    X_est = estimates.poses[nearest_indices(t_e, t_g[keep])]
    X_true = truth.poses[keep]
    pos_m, rot_rad = fr.pose_errors(X_true, X_est)
    pos_mm, rot_deg = pos_m * 1e3, np.degrees(rot_rad)
    tilt, axial, radial = axis_errors(X_true, X_est)
    tilt_deg = np.degrees(tilt)
    mean_nees = coverage = nan
    covs = estimates.covariances
    if covs is not None:
        nees = pose_nees(X_true, X_est, covs[nearest_indices(t_e, t_g[keep])])
        mean_nees, coverage = float(np.mean(nees)), float(np.mean(nees <= CHI2_6_95))
    t0 = int(t_g[0]) if start_ns is None else start_ns
    series = ErrorSeries(((t_g[keep] - t0) * 1e-9).astype(np.float32),
                         pos_mm.astype(np.float32), rot_deg.astype(np.float32))
    return ModeResult(mode, float(pos_mm[-1]), float(rot_deg[-1]),
                      float(np.sqrt(np.mean(pos_mm**2))), float(np.sqrt(np.mean(rot_deg**2))),
                      steps, wall_s, terminal_tilt_err_deg=float(tilt_deg[-1]),
                      rms_tilt_err_deg=float(np.sqrt(np.mean(tilt_deg**2))),
                      terminal_pos_err_axial_mm=float(axial[-1] * 1e3),
                      terminal_pos_err_radial_mm=float(radial[-1] * 1e3),
                      initial_pos_err_mm=float(pos_mm[0]), initial_rot_err_deg=float(rot_deg[0]),
                      mean_nees=mean_nees, coverage_95=coverage, series=series)


CHI2_6_95 = 12.591587243743977  # the 95 % quantile of chi-square with 6 degrees of freedom


def pose_nees(X_true: F64, X_est: F64, P: F64) -> F64:
    """NEES ``delta^T P^-1 delta`` (k,) of pose pairs (k, 4, 4) with covariances (k, 6, 6),
    ``delta`` the EKF's error (``X_true = retract(X_est, delta)``, :mod:`graspstate.common.frames`).
    """
    delta = fr.local_deltas(X_est, X_true)
    return np.einsum("ki,ki->k", delta, np.linalg.solve(P, delta[:, :, None])[:, :, 0])


def find_key(keys: Sequence[str], suffix: str, path: Path | str = "") -> str:
    """The one key of ``keys`` that is ``suffix`` or ends with ``/suffix``."""
    found = [k for k in keys if k == suffix or k.endswith("/" + suffix)]
    if len(found) != 1:
        what = "no channel" if not found else f"{len(found)} channels"
        raise RecordingError(f"{path}: {what} `.../{suffix}` (channels: {', '.join(keys)})")
    return found[0]


def open_run(path: Path | str) -> tuple[RecordingReader, list[str], SceneInit, HandModel,
                                        ObjectModel]:
    """A recording's reader, its keys, its SceneInit and the models it names
    (:func:`load_models`); :class:`RecordingError` without a SceneInit."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", path))
    if not isinstance(scene, SceneInit):
        raise RecordingError(f"{path}: no SceneInit")
    hand, obj = load_models(scene)
    return reader, keys, scene, hand, obj


def load_models(scene: SceneInit) -> tuple[HandModel, ObjectModel]:
    """The hand and object models that ``scene`` names.

    Hand (:func:`~graspstate.common.models.hand.resolve_hand_urdf`): a shipped hand by its URDF
    file name or stem (``graspstate_hand.urdf`` with any folder, as the simulator writes it,
    ``tripod3``), otherwise a URDF path (absolute, or relative to the working directory).
    Object: a shipped name, an object directory or a user-data object name
    (:meth:`ObjectModel.load`).
    """
    try:
        urdf = resolve_hand_urdf(scene.hand_model)
    except FileNotFoundError as exc:
        raise RecordingError(f"hand model {scene.hand_model!r}: {exc}") from None
    return HandModel.from_urdf(urdf), ObjectModel.load(scene.object_model)


EstimateSink = Callable[[Mode, GraspEstimate], None]


def _estimator(mode: Mode, hand: HandModel, obj: ObjectModel, scene: SceneInit, cfg: EkfConfig,
               contact_messages: bool) -> GraspEKF | PnpBaseline:
    if mode is Mode.VISION_PNP:
        return PnpBaseline(scene, hand.nq)
    return GraspEKF(hand, obj, scene, mode, cfg, contact_messages=contact_messages)


class _FeatureFeed:
    """Feature sets in arrival order, handed out as the joint-state clock passes them."""

    def __init__(self, sets: Sequence[Any]) -> None:
        self._sets = sorted(sets, key=lambda s: s.arrival_ns)
        self._next = 0

    def until(self, stamp_ns: int) -> list[Any]:
        start = self._next
        while self._next < len(self._sets) and self._sets[self._next].arrival_ns <= stamp_ns:
            self._next += 1
        return self._sets[start:self._next]


def _feeds(path: Path, hand: HandModel, obj: ObjectModel, modes: Sequence[Mode],
           latency_ms: float | None, end_ns: int | None,
           features: FeatureConfigs) -> tuple[_FeatureFeed, _FeatureFeed, Any]:
    """AprilTag sets, images for extracted features (with their source, or None), by arrival."""
    sources = {s for m in modes for s in m.feature_sources}
    if latency_ms is not None and latency_ms < 0:
        raise ValueError(f"vision latency {latency_ms} ms: expected >= 0")
    tags, images, extractor = _FeatureFeed([]), _FeatureFeed([]), None
    if "apriltag" in sources:
        from graspstate.common.vision.recorded_features import cached_tag_feature_sets

        ms = DEFAULT_VISION_LATENCY_MS if latency_ms is None else latency_ms
        tags = _FeatureFeed(cached_tag_feature_sets(path, obj, round(ms * 1e6), end_ns,
                                                    features.apriltag).sets)
    if "extracted" in sources:
        from graspstate.common.vision.recorded_features import (
            ContourFeatureSource,
            recorded_images,
        )

        ms = DEFAULT_FEATURE_LATENCY_MS if latency_ms is None else latency_ms
        images = _FeatureFeed(recorded_images(path, round(ms * 1e6), end_ns))
        extractor = ContourFeatureSource(hand, obj, features.extracted)
    return tags, images, extractor


def evaluate_recording(path: Path | str, modes: Sequence[Mode] = DEFAULT_MODES,
                       config: EkfConfig | None = None, *, end_ns: int | None = None,
                       duration_s: float | None = None, sink: EstimateSink | None = None,
                       truth_sink: Callable[[str, GroundTruth], None] | None = None,
                       models: tuple[HandModel, ObjectModel] | None = None,
                       X_PO_init: F64 | None = None,
                       vision_latency_ms: float | None = None,
                       features: FeatureConfigs | None = None) -> RecordingResult:
    """Run every mode over ``path`` and score it: up to ``end_ns``, or over the first
    ``duration_s`` seconds of joint states, if given. ``X_PO_init`` (4, 4) replaces the
    recording's initial estimate (its standard deviations stay), e.g. for a Monte Carlo draw.

    ``sink(mode, estimate)`` receives every estimate, ``truth_sink(key, gt)`` every ground truth,
    in time order (for ``--record``). ``models`` = (hand, obj) skips loading them. Camera modes
    get the feature sets of the recording's images, each handed over ``vision_latency_ms`` after
    its capture (default: :data:`DEFAULT_VISION_LATENCY_MS` for AprilTag sets,
    :data:`DEFAULT_FEATURE_LATENCY_MS` for extracted ones;
    :mod:`graspstate.common.vision.recorded_features`), made with ``features`` (default: the
    sources' own parameters, :mod:`graspstate.common.vision.feature_config`). Raises
    :class:`~graspstate.common.recording.RecordingError` for unreadable or incomplete recordings.
    """
    path = Path(path)
    reader = RecordingReader(path)
    channels = {c.key: c for c in reader.channels()}
    keys = list(channels)
    scene_key = find_key(keys, "scene/init", path)
    js_key = find_key(keys, "hand/joint_state", path)
    gt_key = find_key(keys, "ground_truth", path)  # truth/<ns>/ground_truth
    if duration_s is not None:
        cut = channels[js_key].first_ns + round(duration_s * 1e9)
        end_ns = cut if end_ns is None else min(end_ns, cut)
    scene = reader.first(scene_key)
    if not isinstance(scene, SceneInit):
        raise RecordingError(f"{path}: `{scene_key}` holds no SceneInit")
    if X_PO_init is not None:
        scene = msgspec.structs.replace(scene, X_PO_init=Pose.from_matrix(X_PO_init))
    hand, obj = models if models is not None else load_models(scene)
    cfg = config or EkfConfig()
    # contacts in the estimates only when they are recorded (building them costs time)
    filters = {m: _estimator(m, hand, obj, scene, cfg, contact_messages=sink is not None)
               for m in modes}
    tracks = {m: Track() for m in modes}
    wall = dict.fromkeys(modes, 0.0)
    truth = Track()
    first_js = last_js = None
    tag_feed, image_feed, extractor = _feeds(path, hand, obj, modes, vision_latency_ms, end_ns,
                                             features or FeatureConfigs())
    for rec in reader.messages(keys=[js_key, gt_key], end_ns=end_ns):
        msg = rec.message
        if isinstance(msg, GroundTruth):
            truth.append(msg.stamp_ns, msg.X_PO.matrix())
            if truth_sink is not None:
                truth_sink(rec.key, msg)
            continue
        if not isinstance(msg, JointState):
            continue
        first_js = msg.stamp_ns if first_js is None else first_js
        last_js = msg.stamp_ns
        # sets that have arrived by this joint state: fused after it (a set stamped at this
        # very stamp then goes after it, where a rollback would place it too)
        arrived = tag_feed.until(msg.stamp_ns)
        images = image_feed.until(msg.stamp_ns)
        for m, f in filters.items():
            t0 = time.perf_counter()
            if sink is None:  # the scores read the state: no GraspEstimate messages to build
                est = None
                accepted = f.advance(msg)
            else:
                est = f.step(msg)
                accepted = est is not None
            for fs in arrived if "apriltag" in m.feature_sources else ():
                f.fuse_features(fs.camera, fs.features)
            wall[m] += time.perf_counter() - t0
            for item in images if "extracted" in m.feature_sources else ():
                made = extractor.features(f, item)  # the vision stage: not the estimator's time
                t1 = time.perf_counter()
                if made is not None:
                    f.fuse_features(item.camera, made)
                wall[m] += time.perf_counter() - t1
            if not accepted:
                continue
            state = f.state
            assert state is not None  # an accepted step leaves a state
            tracks[m].append(msg.stamp_ns, state.X_PO, state.P[:6, :6].copy())  # read-only
            if sink is not None and est is not None:
                sink(m, est)
    if extractor is not None:
        extractor.close()
    if first_js is None or last_js is None:
        raise RecordingError(f"{path}: no joint states on `{js_key}`")
    results = tuple(replace(score(m.value, tracks[m], truth, filters[m].stats.accepted, wall[m],
                                  start_ns=first_js),
                            feature_sets=filters[m].stats.feature_sets,
                            features_gated=filters[m].stats.features_gated) for m in modes)
    for m in modes:
        log.debug("%s %s: %s", path.name, m.value, filters[m].stats)
    return RecordingResult(str(path), scene.scenario, (last_js - first_js) * 1e-9, results)
