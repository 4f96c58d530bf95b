"""How well the rigid-contact prediction (Eq. 7) describes a recording's object motion.

The estimator moves the object between fusion steps with the twist that best explains the
contact points' velocities, the contacts held fixed on both bodies (``ekf.fit_object_twist``).
This audit compares such predicted motions with the simulator's true ones, over intervals of
``interval_s`` (default: the fusion period) in which the true object origin moves at least
``min_motion_m``, for three kinds of prediction:

- ``simulator``: the contacts the simulator reports (``GroundTruth.contact_links``, their nearest
  points at the true pose) and the true joint velocities: Eq. 7 itself, with nothing estimated;
- ``model``: the links the estimator would take as contacts at the true state (penetrating the
  object model at the true pose and the true joints, ``d < touch_distance_m``);
- ``estimator``: the motion the estimator of ``mode`` predicts, from the shipped initial
  estimate: the sum of its predicted-only steps between two fusion steps (its own contacts at its
  own estimate, measured joints), against the true motion over the same stamps (the truth
  interpolated there, :func:`pose_at`). Its spans are also counted by why they moved the object
  or not (:attr:`PredictionAudit.spans`): ``no_drive`` (fewer than ``predict_min_chains``
  fingers press the estimate), ``squeezed`` (driving contacts, but no step moved the object:
  the squeeze test, ``predict_max_residual``, stopped each, or the joints stood still) or
  ``predicted``.

The first two kinds score only the intervals in which the simulator reports a contact, and
apply no gate (fingers, squeeze test): they measure Eq. 7 and the contact rule, not the
estimator's use of them. Without a fusion rate (``update_rate_hz`` null) the intervals are
1/25 s and the estimator has no predicted-only spans.

Per kind and per part (translation of the object origin in P, m; rotation vector in P, rad),
pooled over intervals: ``cos`` (the sums' cosine, 1 = same direction), ``gain`` (the regression of
the predicted on the true motion, 1 = the right size) and ``residual`` (``sum |p - t|^2 / sum
|t|^2``: 0 = exact, 1 = as far off as predicting no motion at all). The sums are kept, so that
recordings pool (:func:`pooled`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import contacts_from_gjk
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import find_key, open_run
from graspstate.common.messages import GroundTruth, JointState, SceneInit
from graspstate.common.models.hand import HandModel, HandWorkspace
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingError

F64 = NDArray[np.float64]
KINDS = ("simulator", "model", "estimator")
PARTS = ("translation", "rotation")


@dataclass(slots=True)
class MotionSums:
    """Sums over intervals of ``p.t``, ``p.p``, ``t.t`` and ``|p - t|^2`` for one part."""

    n: int = 0
    pt: float = 0.0
    pp: float = 0.0
    tt: float = 0.0
    err: float = 0.0

    def add(self, p: F64, t: F64) -> None:
        self.n += 1
        self.pt += float(p @ t)
        self.pp += float(p @ p)
        self.tt += float(t @ t)
        d = p - t
        self.err += float(d @ d)

    def merge(self, other: MotionSums) -> None:
        self.n += other.n
        self.pt += other.pt
        self.pp += other.pp
        self.tt += other.tt
        self.err += other.err

    def scores(self) -> dict[str, float]:
        """``cos``, ``gain``, ``residual`` (nan without motion) and the interval count."""
        nan = float("nan")
        return {"intervals": self.n,
                "cos": self.pt / np.sqrt(self.pp * self.tt) if self.pp * self.tt > 0 else nan,
                "gain": self.pt / self.tt if self.tt > 0 else nan,
                "residual": self.err / self.tt if self.tt > 0 else nan}


def _sums() -> dict[str, dict[str, MotionSums]]:
    return {k: {p: MotionSums() for p in PARTS} for k in KINDS}


@dataclass(slots=True)
class PredictionAudit:
    """The audit of one recording (or of several, :func:`pooled`)."""

    recording: str
    scenario: str
    mode: str
    sums: dict[str, dict[str, MotionSums]] = field(default_factory=_sums)
    # the estimator's moving spans by outcome: no_drive, squeezed, predicted
    spans: dict[str, int] = field(
        default_factory=lambda: {"no_drive": 0, "squeezed": 0, "predicted": 0})

    def to_json(self) -> dict[str, Any]:
        """Scores per kind and part; a score without motion (nan) is null."""

        def clean(scores: dict[str, float]) -> dict[str, float | None]:
            return {k: None if v != v else v for k, v in scores.items()}

        return {"recording": self.recording, "scenario": self.scenario, "mode": self.mode,
                **{k: {p: clean(s.scores()) for p, s in parts.items()}
                   for k, parts in self.sums.items()},
                "estimator_spans": dict(self.spans)}


def pooled(audits: Iterable[PredictionAudit], name: str = "all") -> PredictionAudit:
    """One audit of the intervals of all ``audits``."""
    out: PredictionAudit | None = None
    for a in audits:
        if out is None:
            out = PredictionAudit(name, "pooled", a.mode)
        for k in KINDS:
            for p in PARTS:
                out.sums[k][p].merge(a.sums[k][p])
        for why, n in a.spans.items():
            out.spans[why] += n
    if out is None:
        raise ValueError("pooled: no audits")
    return out


def with_pooled(audits: list[PredictionAudit]) -> list[PredictionAudit]:
    """``audits`` and, when there are several, their :func:`pooled` audit last."""
    return [*audits, pooled(audits)] if len(audits) > 1 else audits


def motion(X_a: F64, X_b: F64) -> tuple[F64, F64]:
    """The motion from pose ``X_a`` to ``X_b`` (4x4, P): origin translation (m) and rotation
    vector of ``R_b R_a^T`` (rad), both in P."""
    return X_b[:3, 3] - X_a[:3, 3], fr.so3_log(X_b[:3, :3] @ X_a[:3, :3].T)


def audit_prediction(path: Path | str, config: EkfConfig | None = None,
                     mode: Mode | str = Mode.JOINTS, *, interval_s: float | None = None,
                     min_motion_m: float = 3e-4) -> PredictionAudit:
    """The audit of ``path`` (see the module docstring). Raises
    :class:`~graspstate.common.recording.RecordingError` without ground truth or joint states."""
    path, cfg = Path(path), config or EkfConfig()
    mode = mode if isinstance(mode, Mode) else Mode.parse(mode)
    if mode not in (Mode.JOINTS, Mode.JOINTS_TORQUE):
        raise ValueError(f"prediction audit: mode {mode.value}: expected joints or joints+torque")
    period = interval_s if interval_s is not None else 1.0 / (cfg.update_rate_hz or 25.0)
    reader, keys, scene, hand, obj = open_run(path)
    ws = hand.new_workspace()
    gts: list[GroundTruth] = []
    jss: list[JointState] = []
    for rec in reader.messages(keys=[find_key(keys, "hand/joint_state", path),
                                     find_key(keys, "ground_truth", path)]):
        if isinstance(rec.message, GroundTruth):
            gts.append(rec.message)
        elif isinstance(rec.message, JointState):
            jss.append(rec.message)
    if len(gts) < 2 or not jss:
        raise RecordingError(f"{path}: needs ground truth and joint states")
    out = PredictionAudit(str(path), scene.scenario, mode.value)
    _audit_truth(out, gts, hand, ws, obj, cfg, period, min_motion_m)
    _audit_estimator(out, scene, gts, jss, hand, obj, cfg, mode, min_motion_m)
    return out


def _audit_truth(out: PredictionAudit, gts: list[GroundTruth], hand: HandModel,
                 ws: HandWorkspace, obj: ObjectModel, cfg: EkfConfig, period_s: float,
                 min_motion_m: float) -> None:
    damping = cfg.pinv_damping
    names = [link.name for link in hand.links]
    i = 0
    while i < len(gts) - 1:
        a = gts[i]
        j = i + 1
        while j < len(gts) - 1 and (gts[j].stamp_ns - a.stamp_ns) * 1e-9 < period_s - 1e-6:
            j += 1
        b = gts[j]
        i = j
        X_a, X_b = a.X_PO.matrix(), b.X_PO.matrix()
        dp, dr = motion(X_a, X_b)
        if np.linalg.norm(dp) < min_motion_m or not a.contact_links:
            continue
        dt = (b.stamp_ns - a.stamp_ns) * 1e-9
        q_a = np.asarray(a.q_true_rad)
        q_dot = (np.asarray(b.q_true_rad) - q_a) / dt
        cands = contacts_from_gjk(hand, ws, obj, X_a, q_a, max_distance_m=cfg.max_distance_m)
        d = np.asarray(cands.distance_m)
        reported = np.array([names[int(k)] in a.contact_links for k in cands.link_index],
                            dtype=bool)
        for kind, mask in (("simulator", reported), ("model", d < cfg.touch_distance_m)):
            if not mask.any():
                twist = np.zeros(6)  # no contact: the estimator would not move the object
            else:
                twist = ekf.fit_object_twist(cands.select(mask), X_a[:3, 3], q_dot, damping).xi
            out.sums[kind]["translation"].add(twist[:3] * dt, dp)
            out.sums[kind]["rotation"].add(twist[3:] * dt, dr)


def pose_at(stamps_ns: NDArray[np.int64], X: F64, stamp_ns: int) -> F64 | None:
    """The pose at ``stamp_ns`` between samples ``X`` (k, 4, 4) stamped ``stamps_ns`` (sorted):
    the position interpolated linearly, the rotation along the geodesic; None outside them."""
    if not stamps_ns[0] <= stamp_ns <= stamps_ns[-1]:
        return None
    b = int(np.searchsorted(stamps_ns, stamp_ns))
    if stamps_ns[b] == stamp_ns:
        return X[b]
    a = b - 1
    w = (stamp_ns - stamps_ns[a]) / (stamps_ns[b] - stamps_ns[a])
    out = np.eye(4)
    out[:3, 3] = (1.0 - w) * X[a, :3, 3] + w * X[b, :3, 3]
    R_a = X[a, :3, :3]
    out[:3, :3] = R_a @ fr.so3_exp(w * fr.so3_log(R_a.T @ X[b, :3, :3]))
    return out


@dataclass(slots=True)
class _Span:
    """The predicted-only steps between two fusion steps: stamps, summed motion, and whether
    driving contacts were set (the drive changes only at a fusion step)."""

    start_ns: int
    end_ns: int
    dp: F64
    dr: F64
    driven: bool


def _audit_estimator(out: PredictionAudit, scene: SceneInit, gts: list[GroundTruth],
                     jss: list[JointState], hand: HandModel, obj: ObjectModel, cfg: EkfConfig,
                     mode: Mode, min_motion_m: float) -> None:
    gt_t = np.array([g.stamp_ns for g in gts], dtype=np.int64)
    gt_X = np.array([g.X_PO.matrix() for g in gts])
    filt = GraspEKF(hand, obj, scene, mode, cfg, contact_messages=False)

    def close(span: _Span | None) -> None:
        if span is None:
            return
        X_a, X_b = pose_at(gt_t, gt_X, span.start_ns), pose_at(gt_t, gt_X, span.end_ns)
        if X_a is None or X_b is None:
            return
        dp, dr = motion(X_a, X_b)
        if np.linalg.norm(dp) < min_motion_m:
            return
        out.sums["estimator"]["translation"].add(span.dp, dp)
        out.sums["estimator"]["rotation"].add(span.dr, dr)
        still = not (span.dp.any() or span.dr.any())
        out.spans["no_drive" if not span.driven else "squeezed" if still else "predicted"] += 1

    span: _Span | None = None
    for js in jss:
        before = filt.state
        est = filt.step(js)
        after = filt.state
        if est is None or before is None or after is None:
            continue
        if "predicted" not in est.flags:  # a fusion step ends the span before it
            close(span)
            span = None
            continue
        dp, dr = motion(before.X_PO, after.X_PO)
        if span is None:  # starts at the fusion step's posterior
            span = _Span(before.stamp_ns, after.stamp_ns, dp, dr, filt.drive is not None)
        else:
            span.end_ns, span.dp, span.dr = after.stamp_ns, span.dp + dp, span.dr + dr
    close(span)


def format_audits(audits: list[PredictionAudit]) -> list[str]:
    """Report lines: per recording and pooled, each kind's cos / gain / residual per part."""
    rows = with_pooled(audits)
    lines = [f"{'recording':<28}{'kind':<11}{'intervals':>10}  translation cos/gain/resid"
             "   rotation cos/gain/resid"]
    for a in rows:
        for kind in KINDS:
            t, r = (a.sums[kind][p].scores() for p in PARTS)
            lines.append(f"{Path(a.recording).name:<28}{kind:<11}{t['intervals']:>10d}  "
                         f"{t['cos']:>8.2f}{t['gain']:>6.2f}{t['residual']:>7.2f}        "
                         f"{r['cos']:>8.2f}{r['gain']:>6.2f}{r['residual']:>7.2f}")
    for a in rows:
        sp = a.spans
        lines.append(f"{Path(a.recording).name:<28}estimator spans: {sp['predicted']} predicted, "
                     f"{sp['squeezed']} stopped by the squeeze test, {sp['no_drive']} without "
                     "driving contacts")
    lines.append("(moving intervals only; cos 1 and residual 0: the prediction is exact; "
                 "residual 1: as far off as no motion)")
    return lines
