"""``GraspEKF``: the grasp-state EKF stepped on joint-state messages (one object per run).

Port contract
-------------
Input: :class:`~graspstate.common.messages.JointState` (``q_rad`` measured, ``tau_Nm`` optional),
in any joint order whose names match the hand. Output of :meth:`GraspEKF.step`: a
:class:`~graspstate.common.messages.GraspEstimate` stamped like the joint state (or ``None`` when
the joint state was rejected: duplicate or out-of-order stamp, unknown joint names; counted in
:attr:`GraspEKF.stats`, the state unchanged).
:meth:`GraspEKF.advance` is the same step without building the message (offline evaluation
reads :attr:`GraspEKF.state`).

Every joint state gives an estimate at its own stamp. A fusion step (at most every
``1 / update_rate_hz``) predicts and updates; the joint states in between are predicted only
(flag ``predicted``): the object moved by the contacts of the last fusion step (Eq. 7), the
covariance grown by the process noise, so a consumer can tell an extrapolated estimate from a
corrected one. A fusion step:

1. ``q_dot = (q_k - q_j) / dt`` from the previous joint state ``j`` (the bias is constant);
2. candidates once, by GJK at ``(X_PO, q_k - b)`` of the current estimate: the fingers already at
   their new place, the object not yet moved;
3. the mode's contacts: ``joints`` the touching ones (``d < touch_distance_m``, default 0: the
   penetrating ones; the update drives them to ``d = -contact_depth_m``), ``joints+torque``
   also those the torque stage accepts (friction cone, force threshold), even when
   ``d >= 0``. The torque stage sees the touching candidates and the nearest other one per
   finger only (with more per finger, ``(J^T)^+ tau`` spreads each force over all of them: on
   the ketchup recordings this made ~50 % of the accepted contacts false at the true state),
   and lets the touching ones explain the torques before the others get what is left
   (``torque_kinematic_first``); a torque contact with a gap gets its own noise and a tight
   gate (``torque_gate_nis``): ignoring a false inferred contact costs little, resolving a
   penetration is a must;
4. predict (Eq. 7-8) with the penetrating contacts, when they sit on at least
   ``predict_min_chains`` fingers (one finger touching does not hold the object, it slides) and
   a rigid motion explains their velocities (``predict_max_residual``: squeezing fingers move no
   object);
5. update at the predicted state. The contacts were computed before the prediction moved the
   object, so the update is the IEKF form linearised at the last posterior: ``h`` at the
   predicted state is ``h + H (prior ⊖ posterior)`` to first order, no second GJK run. While
   an update moves the state more than ``iterate_tol_m`` / ``iterate_tol_rad`` (a large error,
   a deep penetration), the contacts and torque contacts are found again at the update's
   result and the update redone from the prior there, up to ``iterations`` times (IEKF), and
   only while no step is longer than the last (``iterate_shrink``): when the contact set
   flips between iterates they cycle instead of converging, and the step ends there.

``rigid`` is the baseline without in-hand localisation: the pose stays at the initial estimate.

Visual features and delayed measurements
----------------------------------------
:meth:`GraspEKF.fuse_features` fuses a feature set (pixels of object points seen by one camera,
:mod:`graspstate.common.estimation.pixel_update`) at its capture stamp ``t_c`` in the camera
modes. Images take longer to process than joint states take to arrive, so a set usually comes
after later joint states were fused. The estimator keeps a bounded history (``history_s``) of
every event it fused (joint states and feature sets, in order) with a snapshot of everything a
step reads (:class:`_Memory`: posterior, the last fused and last joint state, the contacts that
drive the prediction, the health window). A set stamped ``t_c``:

- goes after the last event at or before ``t_c`` (a joint state stamped ``<= t_c``, or an earlier
  set placed there); when that is the newest event, it is fused now;
- otherwise the snapshot after that event is restored, the set fused there, and every later
  event re-run from its stored inputs (``rollback``): the result is exactly the estimate the
  same set would have given on time, since a step is a function of the snapshot and its inputs
  only;
- older than the history: dropped and counted; stamped later than the newest joint state by
  more than ``future_tolerance_s``: rejected and counted (a clock error, not a measurement).

The update is applied to the posterior of the joint state it follows (at most one joint period,
5 ms at 200 Hz, before ``t_c``): the object moves less than a pixel's worth in that time.
:attr:`GraspEKF.history`, :meth:`GraspEKF.state_at` read the history.
"""


from __future__ import annotations

import dataclasses
import enum
from collections import deque
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contact_source import ContactSource, LocalContacts
from graspstate.common.estimation.contacts import ContactCandidates, Keep
from graspstate.common.estimation.health import HealthMonitor
from graspstate.common.estimation.interim import Extrapolator, estimate_message
from graspstate.common.estimation.pixel_update import pixel_update
from graspstate.common.estimation.torque import finger_chains
from graspstate.common.log import get_logger
from graspstate.common.messages import FeatureSet, GraspEstimate, JointState, SceneInit
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.camera import PinholeCamera

F64 = NDArray[np.float64]
log = get_logger("estimation.estimator")


class Mode(enum.Enum):
    """Which measurements the EKF fuses (the paper's columns) or which baseline runs."""

    RIGID = "rigid"
    JOINTS = "joints"
    JOINTS_TORQUE = "joints+torque"
    JOINTS_TORQUE_APRILTAG = "joints+torque+apriltag"
    JOINTS_TORQUE_FEATURES = "joints+torque+features"
    JOINTS_TORQUE_APRILTAG_FEATURES = "joints+torque+apriltag+features"
    VISION_PNP = "vision-pnp"  # baseline: solvePnP per image (graspstate.common.vision.pnp)

    @classmethod
    def parse(cls, text: str) -> Mode:
        """The mode named ``text``; ``ValueError`` listing the known names otherwise."""
        try:
            return cls(text.strip())
        except ValueError:
            raise ValueError(f"unknown mode {text!r}; known: {[m.value for m in cls]}") from None

    @property
    def uses_vision(self) -> bool:
        """Whether feature sets are fused (and which sources)."""
        return bool(self.feature_sources)

    @property
    def feature_sources(self) -> tuple[str, ...]:
        """The ``FeatureSet.source`` values this mode fuses."""
        return {Mode.JOINTS_TORQUE_APRILTAG: ("apriltag",),
                Mode.JOINTS_TORQUE_FEATURES: ("extracted",),
                Mode.JOINTS_TORQUE_APRILTAG_FEATURES: ("apriltag", "extracted"),
                Mode.VISION_PNP: ("apriltag",)}.get(self, ())

    @property
    def uses_torque(self) -> bool:
        return self not in (Mode.RIGID, Mode.JOINTS)


@dataclass(frozen=True, slots=True)
class StepInputs:
    """What one accepted joint state brought: stamp (ns), measured joints (rad), torques (N m)."""

    stamp_ns: int
    q_meas_rad: F64
    tau_Nm: F64 | None


@dataclass(frozen=True, slots=True)
class VisualInputs:
    """One feature set as fused: capture stamp (ns), camera, pixels (n, 2) px, object points
    (n, 3) m in O, the pixel std used (px), its source."""

    stamp_ns: int
    camera: PinholeCamera
    pixels_px: F64
    points_O: F64
    sigma_px: float
    source: str


@dataclass(frozen=True, slots=True)
class _Memory:
    """Everything a step reads besides its inputs: restoring it and re-running the later inputs
    reproduces the run (the rollback). Arrays and states are read-only; ``health`` a copy."""

    state: ekf.EkfState | None
    last_fused: StepInputs | None
    last_inputs: StepInputs | None
    drive: ekf.TwistMap | None
    used: ContactCandidates | None
    forces: F64 | None
    last_stamp: int | None
    health: HealthMonitor
    vision_ns: int | None  # capture stamp of the last feature set fused


@dataclass(frozen=True, slots=True)
class HistoryEntry:
    """One fused event (a joint state or a feature set) and the posterior after it.

    ``order_ns`` places it in the history: a joint state's stamp; for a feature set, the stamp
    of the joint state it was fused after."""

    state: ekf.EkfState
    inputs: StepInputs | VisualInputs
    order_ns: int
    memory: _Memory


@dataclass(frozen=True, slots=True)
class FeatureOutcome:
    """What :meth:`GraspEKF.fuse_features` did with one set: ``status`` one of ``fused``,
    ``skipped`` (too few features after the gate; ``reason``), ``ignored`` (a mode or source
    that does not fuse it), ``too_old``, ``future``, ``before_start``; features fused and gated;
    later events re-run (``replayed``, 0 when on time)."""

    status: str
    fused: int = 0
    gated: int = 0
    replayed: int = 0
    reason: str = ""


class _Outcome(NamedTuple):
    """What a step leaves for its GraspEstimate: stamp, the contacts used and their torque
    forces (N), flags."""

    stamp_ns: int
    used: ContactCandidates | None
    forces: F64 | None
    flags: list[str]


@dataclass(slots=True)
class StepStats:
    """Counters of :meth:`GraspEKF.step` outcomes."""

    accepted: int = 0
    fused: int = 0
    predicted: int = 0  # joint states between fusion steps: predicted only
    duplicate: int = 0
    out_of_order: int = 0
    bad_names: int = 0
    gated_contacts: int = 0
    feature_sets: int = 0  # fused
    features_fused: int = 0
    features_gated: int = 0
    images_skipped: int = 0  # too few features after the gate
    features_too_old: int = 0  # sets older than the history: dropped
    features_future: int = 0  # sets stamped after the newest joint state: rejected
    late_sets: int = 0  # sets fused by rollback
    replayed_steps: int = 0
    iterations: int = 0  # IEKF relinearisations beyond the first update
    iterations_capped: int = 0  # fusion steps that ended at ``iterations`` without converging
    iterations_stalled: int = 0  # fusion steps stopped because their iterates stopped shrinking


class GraspEKF:
    """The estimator of one grasp: hand and object models, initial estimate, mode, parameters.

    ``hand``: a :class:`~graspstate.common.models.hand.HandModel`; ``obj``: an
    :class:`~graspstate.common.models.objects.ObjectModel`; ``scene_init`` gives ``X_PO_init`` and
    the initial standard deviations; the state starts at the first joint state's stamp.
    ``contacts``: where the contacts come from (default: computed in this process,
    :class:`~graspstate.common.estimation.contact_source.LocalContacts`); when a source raises
    :class:`~graspstate.common.estimation.contact_source.ContactSourceError`, the step leaves the
    estimator as it was and the error propagates (the joint state may be given again).
    """

    def __init__(self, hand: HandModel, obj: ObjectModel, scene_init: SceneInit, mode: Mode | str,
                 config: EkfConfig | None = None, *,
                 contact_messages: bool | Literal["fused"] = True,
                 contacts: ContactSource | None = None) -> None:
        self.mode = Mode.parse(mode) if isinstance(mode, str) else mode
        if self.mode is Mode.VISION_PNP:
            raise ValueError("vision-pnp is a baseline without a filter: "
                             "graspstate.common.vision.pnp.PnpBaseline")
        self.hand, self.obj, self.scene = hand, obj, scene_init
        self.config = config or EkfConfig()
        # Contacts in the estimates: True every estimate, "fused" only those of fusion steps (a
        # predicted estimate repeats the last step's contacts), False none (faster).
        self.contact_messages = contact_messages
        self.contacts: ContactSource = contacts or LocalContacts(hand, obj)
        self._names = list(hand.joint_names)
        # The finger of each link (-1: palm/trunk), for the torque stage and the prediction.
        self._chain = finger_chains(hand)
        self._X_init = fr.pose(fr.matrix_from_quat_wxyz(scene_init.X_PO_init.quat_wxyz),
                               scene_init.X_PO_init.p_m)
        self._state: ekf.EkfState | None = None
        self._last_fused: StepInputs | None = None
        self._last_inputs: StepInputs | None = None  # the previous accepted joint state
        # What the last fusion step used: its contacts (their twist map drives the predictions
        # in between) and their torque forces (reported with the predicted estimates).
        self._drive: ekf.TwistMap | None = None
        self._used: ContactCandidates | None = None
        self._forces: F64 | None = None
        self._last_stamp: int | None = None
        # The capture stamp of the last feature set fused, and the configuration of the steps
        # a camera informs (smaller object random walks: EkfConfig.sigma_pos_rw_camera_m).
        self._vision_ns: int | None = None
        self._camera_config = self.config.seen_by_camera()
        # Time-ordered, front is the oldest; no entry older than newest - history_s.
        self._history: deque[HistoryEntry] = deque()
        self._seq = 0
        self.health = HealthMonitor()
        self.stats = StepStats()

    # --- read access ------------------------------------------------------------------------

    @property
    def state(self) -> ekf.EkfState | None:
        """The current posterior (None before the first joint state)."""
        return self._state

    @property
    def drive(self) -> ekf.TwistMap | None:
        """The contacts that move the object between fusion steps (from the last one), or None
        when none do (fewer than ``predict_min_chains`` fingers press)."""
        return self._drive

    @property
    def history(self) -> tuple[HistoryEntry, ...]:
        """Snapshots and inputs of the last ``history_s`` seconds, oldest first."""
        return tuple(self._history)

    def state_at(self, stamp_ns: int) -> ekf.EkfState | None:
        """The posterior in force at ``stamp_ns`` (the last entry at or before it), or None when
        ``stamp_ns`` is older than the history."""
        i = self._index_at(stamp_ns)
        return None if i is None else self._history[i].state

    def view_at(self, stamp_ns: int) -> tuple[F64, F64] | None:
        """What a vision stage renders for an image captured at ``stamp_ns``: the estimated
        ``X_PO`` (4, 4) and the bias-corrected joints (nq,) rad of the last joint state at or
        before it; None when that is older than the history."""
        i = self._index_at(stamp_ns)
        if i is None:
            return None
        state = self._history[i].state
        for k in range(i, -1, -1):
            inputs = self._history[k].inputs
            if isinstance(inputs, StepInputs):
                return state.X_PO, inputs.q_meas_rad - state.bias_rad
        return None

    def _index_at(self, stamp_ns: int) -> int | None:
        """Index of the last history entry placed at or before ``stamp_ns`` (None: older)."""
        for i in range(len(self._history) - 1, -1, -1):
            if self._history[i].order_ns <= stamp_ns:
                return i
        return None

    # --- rollback memory --------------------------------------------------------------------

    def _snapshot(self) -> _Memory:
        return _Memory(self._state, self._last_fused, self._last_inputs, self._drive, self._used,
                       self._forces, self._last_stamp, self.health.snapshot(), self._vision_ns)

    def _restore(self, m: _Memory) -> None:
        self._state, self._last_fused, self._last_inputs = m.state, m.last_fused, m.last_inputs
        self._drive, self._used, self._forces = m.drive, m.used, m.forces
        self._last_stamp, self.health = m.last_stamp, m.health.copy()
        self._vision_ns = m.vision_ns

    # --- stepping ---------------------------------------------------------------------------

    def step(self, js: JointState) -> GraspEstimate | None:
        """Fuse one joint state; the estimate at its stamp, or None if it was rejected."""
        out = self._advance(js)
        return None if out is None else self._estimate(*out)

    def advance(self, js: JointState) -> bool:
        """:meth:`step` without building the :class:`GraspEstimate` message (offline evaluation
        reads :attr:`state`; the message costs about as much as a predicted step). False if the
        joint state was rejected."""
        return self._advance(js) is not None

    def _advance(self, js: JointState) -> _Outcome | None:
        if self._last_stamp is not None and js.stamp_ns <= self._last_stamp:
            if js.stamp_ns == self._last_stamp:
                self.stats.duplicate += 1
            else:
                self.stats.out_of_order += 1
            log.debug("joint state %d rejected (last %d)", js.stamp_ns, self._last_stamp)
            return None
        inputs = self._inputs(js)
        if inputs is None:
            self.stats.bad_names += 1
            return None
        self.stats.accepted += 1
        return self._step(inputs)

    def _step(self, inputs: StepInputs) -> _Outcome:
        """One accepted joint state (also when a rollback re-runs it). A contact source error
        leaves the estimator as before (only the state and the stamp change before the last
        query)."""
        state0, stamp0 = self._state, self._last_stamp
        try:
            return self._step_once(inputs)
        except Exception:
            self._state, self._last_stamp = state0, stamp0
            raise

    def _step_once(self, inputs: StepInputs) -> _Outcome:
        self._last_stamp = inputs.stamp_ns
        if self._state is None:
            s = self.scene
            self._state = ekf.initial_state(inputs.stamp_ns, self._X_init, len(self._names),
                                            s.sigma_pos_m, s.sigma_rot_rad, s.sigma_bias_rad)
            out = self._fuse(inputs, first=True)
        elif self._predicted_only(inputs.stamp_ns):
            self.stats.predicted += 1
            out = self._predict_only(inputs)
        else:
            out = self._fuse(inputs, first=False)
        self._last_inputs = inputs
        self._remember(inputs, inputs.stamp_ns)
        return out

    def _inputs(self, js: JointState) -> StepInputs | None:
        q = np.asarray(js.q_rad, dtype=float)
        tau = None if js.tau_Nm is None else np.asarray(js.tau_Nm, dtype=float)
        if js.names != self._names:
            index = {n: i for i, n in enumerate(js.names)}
            if sorted(index) != sorted(self._names) or len(index) != len(js.names):
                log.warning("joint state names %s do not match the hand's %s", js.names,
                            self._names)
                return None
            order = [index[n] for n in self._names]
            q = q[order]
            tau = None if tau is None else tau[order]
        q.setflags(write=False)
        if tau is not None:
            tau.setflags(write=False)
        return StepInputs(js.stamp_ns, q, tau)

    def _remember(self, inputs: StepInputs | VisualInputs, order_ns: int) -> None:
        assert self._state is not None
        self._history.append(HistoryEntry(self._state, inputs, order_ns, self._snapshot()))
        horizon = order_ns - round(self.config.history_s * 1e9)
        while self._history[0].order_ns < horizon:
            self._history.popleft()

    # --- visual features --------------------------------------------------------------------

    def fuse_features(self, camera: PinholeCamera, features: FeatureSet,
                      corrected: list[GraspEstimate] | None = None) -> FeatureOutcome:
        """Fuse ``features`` (pixels seen by ``camera`` at the set's capture stamp) at that stamp,
        rolling back and re-running the later events if it comes late (module docstring). The
        pixel std is the larger of the set's own and ``sigma_pixel_px``.

        ``corrected``: if given, the estimate of every joint state the rollback re-ran is
        appended to it, flagged ``corrected`` (what a service re-publishes). A contact source
        error during the rollback restores the history and state as they were (the set is not
        fused) and propagates."""
        if features.source not in self.mode.feature_sources:
            return FeatureOutcome("ignored", reason=f"mode {self.mode.value} does not fuse "
                                                    f"{features.source} features")
        t = features.stamp_ns
        if self._state is None or self._last_stamp is None:
            return FeatureOutcome("before_start", reason="no joint state yet")
        if t > self._last_stamp + round(self.config.future_tolerance_s * 1e9):
            self.stats.features_future += 1
            return FeatureOutcome("future", reason=f"stamped {(t - self._last_stamp) * 1e-6:.1f} "
                                                   "ms after the newest joint state")
        i = self._index_at(t)
        if i is None:
            self.stats.features_too_old += 1
            return FeatureOutcome("too_old", reason="older than the history")
        vis = VisualInputs(t, camera, np.asarray(features.pixels_px, dtype=float).reshape(-1, 2),
                           np.asarray(features.points_O, dtype=float).reshape(-1, 3),
                           max(features.sigma_px, self.config.sigma_pixel_px), features.source)
        saved, now = tuple(self._history), self._snapshot()
        later = [self._history.pop() for _ in range(len(self._history) - 1 - i)][::-1]
        if later:
            self._restore(self._history[-1].memory)
        stats = dataclasses.replace(self.stats)
        try:
            outcome = self._apply_visual(vis, self._history[-1].order_ns)
            # counted once, here: a rollback re-applies later sets without counting them again
            self.stats.features_gated += outcome.gated
            if outcome.status == "fused":
                self.stats.feature_sets += 1
                self.stats.features_fused += outcome.fused
            else:
                self.stats.images_skipped += 1
            for entry in later:  # the rollback: every later event from its stored inputs
                if isinstance(entry.inputs, StepInputs):
                    out = self._step(entry.inputs)
                    if corrected is not None:
                        out.flags.append("corrected")
                        corrected.append(self._estimate(*out))
                else:
                    self._apply_visual(entry.inputs, entry.order_ns)
        except Exception:
            self._history = deque(saved)
            self._restore(now)
            self.stats = stats
            raise
        if later:
            self.stats.late_sets += 1
            self.stats.replayed_steps += len(later)
        return dataclasses.replace(outcome, replayed=len(later))

    def _apply_visual(self, vis: VisualInputs, order_ns: int) -> FeatureOutcome:
        """Fuse one feature set into the current posterior and remember it."""
        assert self._state is not None
        cfg, prior = self.config, self._state
        if (cfg.sigma_camera_pos_m > 0.0 and cfg.sigma_camera_rot_rad > 0.0
                and vis.camera.camera_id not in prior.camera_ids):
            # its first set: the camera's extrinsic correction joins the state
            prior = ekf.with_camera(prior, vis.camera.camera_id, cfg.sigma_camera_pos_m,
                                    cfg.sigma_camera_rot_rad)
        res = pixel_update(prior, vis.camera, vis.pixels_px, vis.points_O,
                           cfg.pixel_config(), sigma_px=vis.sigma_px)
        gated = int(np.sum(np.isfinite(res.nis) & ~res.used))
        if res.skipped is None:
            self._state = res.state
            self._vision_ns = vis.stamp_ns
            self.health.add(self._state.stamp_ns, res.nis_fused, res.rows_fused, 0,
                            contacts=False)
            outcome = FeatureOutcome("fused", int(res.used.sum()), gated)
        else:
            outcome = FeatureOutcome("skipped", 0, gated, reason=res.skipped)
        self.health.add_features(self._state.stamp_ns, outcome.fused, gated)
        self._remember(vis, order_ns)
        return outcome

    def candidates(self, state: ekf.EkfState, q_meas: F64) -> ContactCandidates:
        """Contact candidates (GJK) at ``state`` for the measured joints ``q_meas`` (rad): those
        the mode can use (:meth:`candidate_keep`)."""
        cfg = self.config
        return self.contacts.candidates(state.X_PO, q_meas - state.bias_rad, cfg.max_distance_m,
                                        self.candidate_keep, cfg.touch_distance_m)

    @property
    def candidate_keep(self) -> Keep:
        """Which candidates :meth:`select_contacts` can use, so that no others are computed:
        the touching ones without torques; with them, also each finger's nearest other one
        (``torque_nearest_per_chain``), or every one (the paper's torque stage)."""
        if not self.mode.uses_torque:
            return Keep.TOUCHING
        return Keep.FINGER_NEAREST if self.config.torque_nearest_per_chain else Keep.ALL

    def select_contacts(self, cands: ContactCandidates, tau: F64 | None,
                        flags: list[str] | None = None) -> tuple[ContactCandidates, F64 | None]:
        """The mode's contacts among ``cands`` and their torque forces (N, (k, 3), or None):
        the penetrating ones, plus (``joints+torque``) those the torque stage accepts; a
        missing ``tau`` adds the flag ``no_torque``."""
        flags = [] if flags is None else flags
        mask = np.asarray(cands.distance_m) < self.config.touch_distance_m
        forces = None
        if self.mode.uses_torque and len(mask):
            if tau is None:
                flags.append("no_torque")
            else:
                accepted, all_forces = self.contacts.torque_contacts(
                    cands, tau, self.config.torque_config())
                mask |= accepted
                forces = all_forces[mask]
        return cands.select(mask), forces

    def _fuse(self, inputs: StepInputs, *, first: bool) -> _Outcome:
        flags: list[str] = ["initial"] if first else []
        post = self._state
        assert post is not None
        if self.mode is Mode.RIGID:
            self._state = post.at_stamp(inputs.stamp_ns)
            self._last_fused = inputs
            self.stats.fused += 1
            return _Outcome(inputs.stamp_ns, None, None, flags)
        cfg = self.config
        cands = self.candidates(post, inputs.q_meas_rad)
        used, forces = self.select_contacts(cands, inputs.tau_Nm, flags)
        drive = self._driving(used)
        if first:
            prior = post
        else:
            last = self._last_inputs
            assert last is not None
            prior = ekf.predict_between(post, last.q_meas_rad, last.stamp_ns, inputs.q_meas_rad,
                                        inputs.stamp_ns, drive,
                                        self.process_config(inputs.stamp_ns))
        # Linearised where the contacts were computed: the last posterior, at the new stamp.
        at = post.with_covariance_of(prior)
        scale = self._noise_scale(inputs.stamp_ns, first)
        res, seen = self._update(prior, at, used, scale)
        health_res, health_seen = res, seen
        # Relinearise while the update moves the state far (a deep penetration, a large initial
        # error): contacts and normals found again at the iterate (Gauss-Newton on the MAP, the
        # IEKF); at joint rate the first update moves little and this costs nothing.
        last_size = np.inf
        for i in range(cfg.iterations):
            step = ekf.state_delta(at, res.state)
            size = max(np.linalg.norm(step[:3]) / cfg.iterate_tol_m,
                       np.linalg.norm(step[3:6]) / cfg.iterate_tol_rad)  # in tolerances
            if size < 1.0:
                break
            if i == cfg.iterations - 1:
                self.stats.iterations_capped += 1
                break
            if cfg.iterate_shrink is not None and size > cfg.iterate_shrink * last_size:
                # Not contracting: the contact set flips between the iterates (a cycle of period
                # 2-4 at a grasp's start), so more iterations only pick an arbitrary point of
                # it. The update linearised at the last iterate stands.
                self.stats.iterations_stalled += 1
                break
            last_size = size
            self.stats.iterations += 1
            at = res.state.with_covariance_of(prior)
            used, forces = self.select_contacts(self.candidates(at, inputs.q_meas_rad),
                                                inputs.tau_Nm)
            drive = self._driving(used)
            res, seen = self._update(prior, at, used, scale)
        gated = int((~res.used).sum())
        # A gated torque contact with a gap is a false inference set aside (by design); a gated
        # penetration is a measurement the filter cannot explain.
        self.health.add(inputs.stamp_ns, health_res.nis_fused, health_res.rows_fused,
                        int((~health_res.used & health_seen).sum()))
        if gated:
            self.stats.gated_contacts += gated
            flags.append("gated")
        if len(used.distance_m) == 0:
            flags.append("no_contacts")
        self._state = res.state
        self._last_fused = inputs
        self._drive = (None if drive is None or len(drive.distance_m) == 0 else
                       ekf.TwistMap.of(drive, res.state.X_PO[:3, 3], cfg.pinv_damping))
        self._used, self._forces = used, forces
        self.stats.fused += 1
        return _Outcome(inputs.stamp_ns, used, forces, flags)

    def _update(self, prior: ekf.EkfState, at: ekf.EkfState, used: ContactCandidates,
                scale: float) -> tuple[ekf.UpdateResult, NDArray[np.bool_]]:
        """The contact update of ``prior`` with ``used`` found at the iterate ``at``, and which
        contacts were seen (penetrating) rather than inferred from torques."""
        cfg = self.config
        # Kinematic contacts (penetrating) are seen; torque contacts with a gap only inferred.
        seen = np.asarray(used.distance_m) < cfg.touch_distance_m
        sigma = np.where(seen, cfg.sigma_contact_m, cfg.sigma_torque_contact_m)
        gate = np.where(seen, cfg.gate_nis, cfg.torque_gate_nis)
        res = ekf.update_with_info(prior, self._pressed(used), cfg, at=at, sigma_m=sigma,
                                   gate_nis=gate, noise_scale=scale)
        return res, seen

    def _driving(self, used: ContactCandidates) -> ContactCandidates | None:
        cfg = self.config
        pressing = np.asarray(used.distance_m) < -cfg.predict_min_penetration_m
        pressed = used if pressing.all() else used.select(pressing)
        chains = np.unique(self._chain[np.asarray(pressed.link_index)])
        # One touching finger does not hold the object (it may slide): no drive then.
        return pressed if len(chains) >= cfg.predict_min_chains else None

    def process_config(self, stamp_ns: int) -> EkfConfig:
        """The configuration of a prediction to ``stamp_ns``: the camera's random walks when a
        feature set captured at most ``camera_rw_window_s`` earlier has been fused, else
        :attr:`config` (:meth:`EkfConfig.seen_by_camera`). A function of the fused inputs, so a
        rollback re-runs it as on time."""
        v = self._vision_ns
        if v is not None and stamp_ns - v <= round(self.config.camera_rw_window_s * 1e9):
            return self._camera_config
        return self.config

    def _noise_scale(self, stamp_ns: int, first: bool) -> float:
        """Factor on the contact noise of an update at ``stamp_ns``: ``sqrt(period / dt)`` with
        ``dt`` the time since the last update, capped at the period (1 for the first)."""
        period = self.config.contact_noise_period_s
        if period is None or first or self._last_fused is None:
            return 1.0
        dt = (stamp_ns - self._last_fused.stamp_ns) * 1e-9
        return float(np.sqrt(period / min(max(dt, 1e-6), period)))

    def _predict_only(self, inputs: StepInputs) -> _Outcome:
        """A joint state between fusion steps: the state moved by the last fusion step's contacts
        over the time since the previous joint state, the covariance grown (flag
        ``predicted``)."""
        post, last = self._state, self._last_inputs
        assert post is not None and last is not None
        self._state = ekf.predict_between(post, last.q_meas_rad, last.stamp_ns,
                                          inputs.q_meas_rad, inputs.stamp_ns, self._drive,
                                          self.process_config(inputs.stamp_ns))
        return _Outcome(inputs.stamp_ns, self._used, self._forces, ["predicted"])

    def _pressed(self, cands: ContactCandidates) -> ContactCandidates:
        """``cands`` as the update sees them: each link ``contact_depth_m`` deeper than at rest,
        i.e. ``c_f`` moved out along the normal, so that ``h = 0`` where ``d = -depth``."""
        depth = self.config.contact_depth_m
        if depth == 0.0 or len(cands.distance_m) == 0:
            return cands
        return dataclasses.replace(cands, c_f_P=cands.c_f_P + depth * cands.normal_P,
                                   distance_m=cands.distance_m + depth)

    def _estimate(self, stamp_ns: int, used: ContactCandidates | None, forces: F64 | None,
                  flags: list[str]) -> GraspEstimate:
        assert self._state is not None
        self._seq += 1
        return estimate_message(self.mode.value, self.hand, stamp_ns, self._state, self._seq,
                                self.health, used, forces, flags, self.contact_messages)

    # --- interim estimates ------------------------------------------------------------------

    def _predicted_only(self, stamp_ns: int) -> bool:
        """Whether a joint state at ``stamp_ns`` after the first is predicted only: within the
        update period of the last fusion step (never in ``rigid``, which has no prediction)."""
        return (self.mode is not Mode.RIGID and self._last_fused is not None
                and stamp_ns - self._last_fused.stamp_ns < self.config.update_period_ns)

    def fusion_due(self, stamp_ns: int) -> bool:
        """Whether a joint state stamped ``stamp_ns`` would be a fusion step (contact queries and
        an update) rather than a predicted one; False for the first joint state, rejected
        stamps and the modes without contacts."""
        if self.mode in (Mode.RIGID, Mode.VISION_PNP) or self._last_fused is None:
            return False
        if self._last_stamp is not None and stamp_ns <= self._last_stamp:
            return False
        return not self._predicted_only(stamp_ns)

    def extrapolator(self) -> Extrapolator:
        """Interim estimates from the current state, for the joint states that arrive while a
        fusion step runs (:mod:`graspstate.common.estimation.interim`)."""
        if self._state is None or self._last_inputs is None:
            raise RuntimeError("GraspEKF.extrapolator: no joint state stepped yet")
        return Extrapolator(mode=self.mode.value, hand=self.hand,
                            config=self.process_config(self._state.stamp_ns),
                            state=self._state, last_inputs=self._last_inputs, drive=self._drive,
                            used=self._used, forces=self._forces, health=self.health.copy(),
                            seq=self._seq, contact_messages=self.contact_messages,
                            inputs_of=self._inputs)
