"""Parameters of the grasp-state EKF, each with its meaning, unit and default beside it.

One frozen :class:`EkfConfig` is shared by the pure filter math (:mod:`.ekf`) and the stepping
estimator (:mod:`.estimator`); a service or a parameter file overrides single keys through
:meth:`EkfConfig.from_mapping`.

Noise figures are standard deviations; the filter squares them. "Per sqrt(s)" is a random walk:
over ``dt`` seconds the variance grows by ``sigma**2 * dt``, whatever the step rate.

How the defaults were chosen: ``graspstate eval`` on the five shipped simulated recordings
(20 s each, joints at 200 Hz), mean terminal position / orientation error over the five,
``joints`` | ``joints+torque`` (``rigid``: 21.0 mm / 22.0 deg). First round (previous defaults:
force threshold 5 N, orientation random walk 2 deg/sqrt(s)):

========================================================  ===================  ===================
configuration                                             joints               joints+torque
========================================================  ===================  ===================
defaults (FULL, sigma_tangent 5 mm, 25 Hz, 1 iteration)   7.1 mm / 11.2 deg    9.2 mm / 10.3 deg
measurement NORMAL (normal rows only)                     20.9 mm / 16.9 deg   16.2 mm / 19.6 deg
FULL, isotropic (sigma_tangent = sigma_contact)           11.5 mm / 18.3 deg   12.4 mm / 20.6 deg
iterations 2 (contacts re-run once more per step)         10.2 mm / 11.0 deg    7.2 mm /  9.0 deg
update_rate_hz 10                                         7.0 mm / 13.4 deg    6.6 mm / 12.0 deg
update_rate_hz 50                                         9.4 mm / 12.5 deg   10.2 mm / 14.5 deg
every joint state (200 Hz)                                11.7 mm / 16.1 deg   13.7 mm / 21.0 deg
========================================================  ===================  ===================

Second round, on the shipped recordings and two more seeds (``graspstate sim S --seed 11`` and
``--seed 12``, no camera), ``joints+torque``, mean terminal position / orientation / tilt of
z_O over the 15 runs (the orientation mean is dominated by the pen's unobservable roll):

=============================================================  ==========================
configuration                                                  joints+torque (15 runs)
=============================================================  ==========================
previous defaults (5 N, 2 deg/sqrt(s))                         9.4 mm / 15.7 deg / 8.5 deg
force_threshold_N 8                                            5.5 mm / 12.5 deg / 5.8 deg
force_threshold_N 10                                           5.6 mm / 13.2 deg / 8.0 deg
8 N + sigma_rot_rw 3 deg/sqrt(s) (**defaults**)                5.5 mm / 11.5 deg / 5.0 deg
8 N + sigma_rot_rw 4 deg/sqrt(s)                               5.9 mm / 10.8 deg / 5.0 deg
8 N + sigma_pos_rw 8 mm/sqrt(s)                                9.0 mm / 12.7 deg / 7.1 deg
8 N + touch_distance_m 0.5 mm (joints: 6.6 mm / 13.5 deg)      8.1 mm / 15.1 deg / 6.4 deg
8 N + contact_depth_m 0.5 mm (two seeds only)                  10.7 mm / 17.3 deg
8 N + torque_gate_nis 16 (two seeds only)                      7.1 mm / 11.9 deg
8 N + sigma_torque_contact_m 1 mm                              6.1 mm / 12.3 deg / 6.7 deg
8 N + update_rate_hz 50                                        7.0 mm / 12.5 deg / 5.5 deg
8 N + friction_angle 35 deg                                    6.2 mm / 13.8 deg / 6.1 deg
8 N + iterations 2 (two seeds only)                            8.5 mm / 13.1 deg
=============================================================  ==========================

The run-to-run spread is large (one seed's cell can move by 5 mm for a small change), so only
changes that helped on every seed and have a physical reason were kept.

Third round (the estimator issue), on the tuning set (``recordings/sets.yaml``: 14 valid runs x 3
initial estimates drawn from the stated 2 cm / 5 deg, Monte Carlo medians over the 42 runs):
the covariance was far too small (median NEES 60 joints, 254 joints+torque with the torque
change below; consistent: 6).
Contact noise 0.5 -> 2 mm (what the models miss), tangential rows 5 -> 30 mm (they carry no
measurement and pinned unobservable directions), pose random walks 4 mm / 3 deg -> 8 mm / 0.1 rad
per sqrt(s): joints NEES 60 -> 11, terminal position 19.3 -> 18.4 mm. Torque stage with the
kinematic contacts explaining the torques first: joints+torque NEES 47 -> 32, position 21.2 ->
17.4 mm; torque contacts at 5 mm: NEES 29; update iterations 1 -> 10 (relinearised only while an
update moves far): NEES 11 / 24, position 17.1 / 17.0 mm; torque contacts at 20 mm: NEES 21,
16.4 mm; contact noise per 0.2 s instead of 0.04 s (``contact_noise_period_s``): NEES 7 / 10,
position 18.0 / 16.6 mm. Figures on the reporting set and the
rate table: ``docs/results.md``, "Estimator issue".

Fourth round (2026-12-22), the same tuning set with 10 draws per run (140 runs per mode): the
mean NEES was still above 12 on water (13.8 joints, 18.9 joints+torque). The contact noise period
(the time over which a contact's error stays the same) was taken as the shortest of 0.2 / 0.35 /
0.5 / 0.7 s that brings every scenario but the pen into 3-12 in both joint modes: 0.7 s (largest
NEES 13.8 / 18.9 -> 10.7 / 11.8; median position 21.2 / 20.7 -> 19.4 / 19.5 mm, rotation 12.3 /
11.9 -> 13.5 / 12.2 deg; diverged 10 / 9 -> 6 / 7 of 120 draws of the bottles).

Fifth round (2026-12-23), the same tuning set, 10 draws per run, ``joints+torque+apriltag`` on
the 12 runs with a tag: its mean NEES was 2.8 / 1.3 / 1.3 / 7.1 (ketchup / brush / water /
shampoo, median over runs), the orientation std 2-3 deg per axis against errors of 0.2-0.5 deg.
The object's random walks while a camera sees it (``sigma_*_rw_camera_*``), position / rotation
per sqrt(s): 8 mm / 0.05 rad NEES 3.3 / 2.0 / 2.5 / 7.2; **8 mm / 0.03 rad** 4.2 / 4.7 / 4.7 /
7.4; 8 mm / 0.02 rad 5.8 / 12.0 / 13.6 / 7.6; 4 mm / 0.03 rad 6.5 / 4.9 / 7.3 / 8.4. Median
terminal errors moved by at most 0.5 mm and 0.7 deg between them; 8 mm / 0.03 rad is the
smallest change that brings every tagged scenario into 3-12. The same walks in every mode
instead: 8 mm / 0.03 rad puts the joint modes' NEES at 9-20, 4 mm / 0.05 rad at 9-24.
"""


from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from graspstate.common.estimation.torque import TorqueConfig

if TYPE_CHECKING:  # pixel_update imports the EKF, which imports this module
    from graspstate.common.estimation.pixel_update import PixelUpdateConfig


class MeasurementModel(enum.Enum):
    """How a contact constrains the state (Pfanne et al., Eq. 9 and 16).

    ``FULL``: three rows per contact, ``h = c_f - c_o`` (the paper's form), in the contact frame
    (normal, two tangents). The tangential rows treat ``c_o`` and ``c_f`` as material points that
    must stay together (no sliding), which is not what GJK returns when the state changes (the
    nearest points slide): with their own, larger noise ``sigma_tangent_m`` they act as a soft
    no-slip prior. ``sigma_tangent_m = sigma_contact_m`` is the paper's isotropic form.
    ``NORMAL``: one row per contact, ``h = n^T (c_f - c_o)`` = the signed distance, whose gradient
    ``n^T (-A, -J)`` is exact for smooth convex pieces: the smooth part of the constraint only.
    """

    FULL = "full"
    NORMAL = "normal"


@dataclass(frozen=True, slots=True)
class EkfConfig:
    """Every tunable of the EKF and of the estimator that steps it (SI units)."""

    # --- process noise Q (random walks, per sqrt(second)) ---------------------------------------
    # Object pose random walks (m / sqrt(s), rad / sqrt(s)): what the contact prediction of
    # Eq. 7 misses (rolling, sliding, the motion before the contacts hold). 8 mm and 0.1 rad
    # (5.7 deg), chosen on the tuning set (docs/results.md, "Estimator issue"): with 4 mm and
    # 3 deg the Monte Carlo NEES was 4-10 times too large.
    sigma_pos_rw_m: float = 0.008
    sigma_rot_rw_rad: float = 0.1
    sigma_bias_rw_rad: float = math.radians(0.05)  # joint-bias random walk (rad / sqrt(s))
    # The object's random walks while a camera sees it: for a step stamped at most
    # camera_rw_window_s after the capture of the last feature set fused. The two above stand
    # for more than the object's motion: the contact model's errors, which stay while a contact
    # rests on the same spot (docs/results.md, "Vision issue": with them the AprilTag mode's
    # rotation std stayed at 2-3 deg against errors of 0.2-0.5 deg, NEES 1.3-2.1). A camera
    # corrects those errors, so while features come, only the motion is left. None: the
    # values above. Chosen on the tuning set (module docstring, fifth round).
    sigma_pos_rw_camera_m: float | None = 0.008
    sigma_rot_rw_camera_rad: float | None = 0.03
    camera_rw_window_s: float = 1.0
    # Prediction noise proportional to the predicted motion: std of each pose component grows by
    # this fraction of the predicted displacement of that step (rolling/slipping contacts make the
    # rigid-contact prediction of Eq. 7 wrong in proportion to the motion).
    motion_noise_frac: float = 0.1

    # --- contact measurement (Eq. 9-19) -------------------------------------------------------
    measurement: MeasurementModel = MeasurementModel.FULL  # see MeasurementModel
    # std of the "perfect" measurement c_f - c_o = 0 (m): 2 mm, the size of what the models
    # miss (object shape and scale, link lengths, elastic joints, soft contacts); 0.5 mm made
    # every contact a near-equality and the covariance collapsed in weakly observable directions
    sigma_contact_m: float = 0.002
    # FULL only: std of its tangential rows (m, >= the normal). GJK's nearest points slide on
    # the surface, so these rows carry no measurement: they only keep the object from sliding
    # far along the fingers in one step. 30 mm: at 5-10 mm, ten contacts pinned the position
    # along a bottle's axis to 2-3 mm while the error there was 30 mm.
    sigma_tangent_m: float = 0.03
    # std for torque contacts that do not penetrate the estimate (d >= 0): a torque contact is
    # inferred, not seen: it says that a finger touches, not how far the estimate is off there,
    # and a false one must not pull hard (m). 20 mm, about a phalanx: on the tuning set 5 / 10 /
    # 20 mm gave NEES 24 / 21 / 21 and position 17.0 / 16.9 / 16.4 mm (joints+torque)
    sigma_torque_contact_m: float = 0.02
    # Depth at which a touching link sits in the object (m): the measurement is
    # ``c_f - c_o = -contact_depth_m * n`` instead of 0. Soft fingertips and soft contact
    # models press in (MuJoCo's here: ~0.5 mm at rest); 0 is the paper's rigid form.
    contact_depth_m: float = 0.0
    # Candidates closer than this (m) count as touching (kinematic contacts), not only d < 0:
    # a link resting on the surface must not flicker in and out of the update with the noise.
    touch_distance_m: float = 0.0
    # Mahalanobis gate per contact: a contact whose normalised innovation squared (summed over
    # its rows) exceeds this is left out of the update ("absurd" innovations only).
    gate_nis: float = 400.0
    # The gate of torque contacts that do not penetrate: tighter, as ignoring a false inferred
    # contact is harmless while a penetration must be resolved whatever it takes
    torque_gate_nis: float = 9.0
    # Most update iterations per fusion step (IEKF): while an update moves the object farther
    # than iterate_tol_m / iterate_tol_rad, contacts, normals and torque contacts are found again
    # at the updated state and the update is redone from the prior there; >= 1
    iterations: int = 10
    iterate_tol_m: float = 0.001
    iterate_tol_rad: float = 0.01
    # A relinearisation's step must not be longer than the last one's times this factor (both
    # in units of the tolerances), else the iterates stopped converging and the step ends with
    # the update at the last iterate; null: iterate to the cap. Chosen on the tuning set
    # (14 runs x 3 draws): 1.0 changes the median error of no run and the mean of the
    # per-run medians by -0.1 / +0.4 mm and -0.1 / -0.2 deg (joints / joints+torque), within
    # the draws' noise, and ends the limit cycles that made the 10-iteration steps (ketchup's
    # grasp start: 7 capped steps -> 1, relinearisations 79 -> 27 in its first 8 s).
    iterate_shrink: float | None = 1.0
    eig_floor: float = 1e-12  # smallest eigenvalue kept in P (variance units: m^2, rad^2)
    # Tikhonov damping of G^+ (m^2): twist directions whose singular value is below ~1 cm (a
    # rotation about a near line of contacts) are damped out instead of amplified
    pinv_damping: float = 1e-4

    # --- contact detection -------------------------------------------------------------------
    max_distance_m: float = 0.01  # candidate pairs within this distance are returned by GJK
    friction_angle_rad: float = math.radians(45.0)  # torque contacts: half-angle of the cone
    # torque contacts: smallest accepted contact force (N). 8, not the paper's 5: at the true
    # state (q_true, X_PO true) of the shipped recordings, the pseudo-inverse gives the
    # non-touching candidates the torque stage sees forces of median 8-15 N (it spreads each
    # finger's force over its candidates); 5 N accepts 31 % of them, 8 N 24 %, while the true
    # contacts carry a median 16-20 N.
    force_threshold_N: float = 8.0
    # The torque stage sees the penetrating candidates and only the nearest other one per
    # kinematic chain (finger); False: every candidate (the paper's form).
    torque_nearest_per_chain: bool = True
    # The penetrating candidates explain the torques first, the ones with a gap get the rest
    # (TorqueConfig.kinematic_first); False: one pseudo-inverse over all (the paper's form).
    torque_kinematic_first: bool = True
    # Prediction (Eq. 7) uses the contacts the mode allows, penetrating deeper than this (m) for
    # kinematic ones (a grazing contact barely drives the object).
    predict_min_penetration_m: float = 0.0
    # Driving contacts on fewer kinematic chains (fingers; the links no joint moves count as one)
    # than this: no motion is predicted (one finger touching the object does not hold it; it
    # slides or pushes, and Eq. 7 would drag the object along).
    predict_min_chains: int = 2
    # No motion is predicted when the rigid fit leaves more than this fraction of the contact
    # velocities unexplained (|A xi - J q_dot| / |J q_dot|): squeezing fingers move no object.
    predict_max_residual: float = 0.5

    # The contact noise figures above hold for updates this far apart (s). An update dt after
    # the previous one uses them times sqrt(period / dt) (dt capped at the period), so the
    # information a constraint brings per second does not grow with the fusion rate: a contact
    # seen at 200 Hz is not eight times as certain as at 25 Hz. None: the figures per update,
    # whatever the rate (the paper's form). 0.7 s, not 0.04: a contact's error (the object's
    # shape and scale, link lengths, elastic joints) stays while it rests on the same spot, so
    # independent information comes about that often, not at every update. On the tuning set
    # 0.2 s took the NEES from 11 / 21 to 7 / 10 (joints / joints+torque, 3 draws per run); with
    # 10 draws per run water and ketchup were still above 12, and 0.7 s is the shortest of 0.2 /
    # 0.35 / 0.5 / 0.7 that brings every scenario but the pen into 3-12 in both joint modes
    # (module docstring, fourth round).
    contact_noise_period_s: float | None = 0.7


    # --- vision (graspstate.common.estimation.pixel_update) ----------------------------------
    # std of a feature's pixel (px). Not the detector's sub-pixel noise: the camera's X_PC is
    # calibrated to a few mm / a few tenths of a degree, which puts AprilTag corners 3.6-6.2 px
    # (median) off their projection at the true pose on the shipped recordings, the same in
    # every image. Chosen on the tuning set (14 valid runs, joints+torque+apriltag, each run's
    # own start): 2 / 4 / 6 / 10 px gave median terminal errors 4.0 / 3.5 / 3.5 / 3.6 mm and
    # 2.0 / 2.2 / 2.4 / 2.9 deg, mean NEES 2.7 / 2.5 / 2.4 / 2.9.
    # With the calibration's error estimated (below), the pixel noise no longer has to cover it
    # (2026-12-22, tuning set, joints+torque+apriltag: calibration states 4 mm / 0.01 rad with
    # 1 / 1.5 / 2.5 / 4 px gave median terminal errors 4.9 / 5.0 / 5.1 / 5.0 mm and
    # 0.71 / 0.74 / 0.80 / 0.99 deg, p90 10.3 / 9.3 / 8.8 / 8.6 mm; without the states, 4 px:
    # 5.8 mm, 1.67 deg).
    sigma_pixel_px: float = 1.5
    pixel_gate_nis: float = 13.8  # chi-square(2) at 0.999: a feature's 2x2 innovation gate
    # Camera extrinsics as states (graspstate.common.estimation.camera_states): the prior std
    # per axis of each camera's calibration error (a hand-eye calibration's accuracy); either 0:
    # the calibration is taken as exact. Chosen on the tuning set (12 tagged runs, Monte Carlo
    # of 10 draws; medians over runs of the median / p95 terminal position error per scenario):
    # exact (4 px) ketchup 6.6 / 6.8, shampoo 9.7 / 27.7, brush 4.1 / 4.1, water 2.5 / 2.5 mm;
    # 4 mm / 0.01 rad 5.1 / 8.1, 9.4 / 28.6, 4.3 / 6.1, 3.4 / 4.1; 2 mm / 0.005 rad 4.7 / 6.2,
    # 9.4 / 27.9, 4.1 / 4.6, 3.3 / 3.4 (rotation 1.6 / 5.5 / 0.4 / 0.2 deg against 2.8 / 5.5 /
    # 0.5 / 1.5 exact). A wider prior lets more of a draw's initial error settle in the camera.
    sigma_camera_pos_m: float = 0.002
    sigma_camera_rot_rad: float = 0.005
    min_features_per_image: int = 4  # fewer after the gate: the image is skipped
    # Features older than the history (history_s) are dropped; newer than the newest joint
    # state by more than this are rejected as stamped in the future (s).
    future_tolerance_s: float = 0.05

    # --- stepping ----------------------------------------------------------------------------
    update_rate_hz: float | None = 25.0  # fusion rate (Hz); None = every joint state
    history_s: float = 2.0  # how long state snapshots are kept for rollback (s)

    def __post_init__(self) -> None:
        for name, spec in PARAMETERS.items():
            problem = spec.problem(getattr(self, name))
            if problem:
                raise ValueError(f"EkfConfig.{name} is {getattr(self, name)!r}, {problem}")

    @property
    def update_period_ns(self) -> int:
        """Smallest time between two fusion steps (ns); 0 = every joint state."""
        return 0 if self.update_rate_hz is None else round(1e9 / self.update_rate_hz)

    def torque_config(self) -> TorqueConfig:
        """The torque stage's parameters (shared with the torque service, so that a distributed
        run selects the same torque contacts as the in-process estimator)."""
        return TorqueConfig(friction_angle_rad=self.friction_angle_rad,
                            force_threshold_N=self.force_threshold_N,
                            nearest_per_chain=self.torque_nearest_per_chain,
                            touch_distance_m=self.touch_distance_m,
                            kinematic_first=self.torque_kinematic_first)

    def pixel_config(self) -> PixelUpdateConfig:
        """The visual update's parameters (:mod:`graspstate.common.estimation.pixel_update`)."""
        from graspstate.common.estimation.pixel_update import PixelUpdateConfig

        return PixelUpdateConfig(sigma_px=self.sigma_pixel_px, gate_nis=self.pixel_gate_nis,
                                 min_features=self.min_features_per_image,
                                 iterations=self.iterations, eig_floor=self.eig_floor)

    def seen_by_camera(self) -> EkfConfig:
        """This configuration with the object's random walks of a step a camera informs
        (``sigma_*_rw_camera_*``; the others where those are None)."""
        pos, rot = self.sigma_pos_rw_camera_m, self.sigma_rot_rw_camera_rad
        return self.replace(sigma_pos_rw_m=self.sigma_pos_rw_m if pos is None else pos,
                            sigma_rot_rw_rad=self.sigma_rot_rw_rad if rot is None else rot)

    def replace(self, **changes: Any) -> EkfConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> EkfConfig:
        """From a parameter file's mapping; unknown keys raise ``ValueError`` naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown EKF parameters {unknown}; known: {sorted(names)}")
        kwargs = dict(values)
        if "measurement" in kwargs and not isinstance(kwargs["measurement"], MeasurementModel):
            kwargs["measurement"] = MeasurementModel(kwargs["measurement"])
        for f in dataclasses.fields(cls):
            # numbers written as text ("1e-6" is a string to YAML 1.1) become numbers
            if isinstance(kwargs.get(f.name), str) and isinstance(f.default, float | int):
                try:
                    kwargs[f.name] = type(f.default)(kwargs[f.name])
                except ValueError:
                    raise ValueError(f"EKF parameter {f.name}: {kwargs[f.name]!r} is not a "
                                     f"{type(f.default).__name__}") from None
        return cls(**kwargs)


@dataclass(frozen=True, slots=True)
class ParameterSpec:
    """What a parameter file may set for one :class:`EkfConfig` field: the section it is listed
    under (by sensor or stage, as robot_localization groups its parameters), a one-line
    description (``graspstate config --dump``), its kind and its allowed range."""

    section: str
    doc: str
    kind: str  # "float" | "int" | "bool" | "enum"
    low: float | None = None  # bound on the value (None: unbounded)
    low_open: bool = False  # True: value > low; False: value >= low
    high: float | None = None  # value < high
    optional: bool = False  # None allowed (and what it means is in ``doc``)

    def problem(self, value: Any) -> str:
        """Why ``value`` is not allowed ("" when it is): wrong type or out of range."""
        if value is None:
            return "" if self.optional else "expected a value, not null"
        if self.kind == "enum":
            ok = isinstance(value, MeasurementModel)
            return "" if ok else f"expected one of {[m.value for m in MeasurementModel]}"
        if self.kind == "bool":
            return "" if isinstance(value, bool) else "expected true or false"
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"expected {'an integer' if self.kind == 'int' else 'a number'}"
        if self.kind == "int" and not isinstance(value, int):
            return "expected an integer"
        if not math.isfinite(value):
            return "expected a finite number"
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return f"expected {'>' if self.low_open else '>='} {self.low:g}{self._high_text()}"
        if self.high is not None and not value < self.high:
            return f"expected < {self.high:g}"
        return ""

    def _high_text(self) -> str:
        return f" and < {self.high:g}" if self.high is not None else ""

    def range_text(self) -> str:
        """The allowed values in words, e.g. ``> 0`` or ``>= 1 or null``."""
        if self.kind == "enum":
            text = " | ".join(m.value for m in MeasurementModel)
        elif self.kind == "bool":
            text = "true | false"
        elif self.low is None:
            text = "any number"
        else:
            text = f"{'>' if self.low_open else '>='} {self.low:g}{self._high_text()}"
        return text + (" or null" if self.optional else "")


def _pos(section: str, doc: str, optional: bool = False) -> ParameterSpec:
    return ParameterSpec(section, doc, "float", low=0.0, low_open=True, optional=optional)


def _nonneg(section: str, doc: str) -> ParameterSpec:
    return ParameterSpec(section, doc, "float", low=0.0)


# Every EkfConfig field, once: section, one-line description, type and range. The comments in the
# class say why each default is what it is; a test checks this table against the fields.
PARAMETERS: Mapping[str, ParameterSpec] = {
    "sigma_pos_rw_m": _pos("process_noise", "object position random walk (m/sqrt(s))"),
    "sigma_rot_rw_rad": _pos("process_noise", "object rotation random walk (rad/sqrt(s))"),
    "sigma_bias_rw_rad": _nonneg("process_noise", "joint-bias random walk (rad/sqrt(s))"),
    "sigma_pos_rw_camera_m": _pos(
        "process_noise", "object position random walk while a camera sees it (m/sqrt(s)); "
        "null: sigma_pos_rw_m", optional=True),
    "sigma_rot_rw_camera_rad": _pos(
        "process_noise", "object rotation random walk while a camera sees it (rad/sqrt(s)); "
        "null: sigma_rot_rw_rad", optional=True),
    "camera_rw_window_s": _nonneg(
        "process_noise", "a camera sees the object until this long after the capture of the "
        "last feature set fused (s)"),
    "motion_noise_frac": _nonneg("process_noise",
                                 "prediction std per unit of predicted motion (fraction)"),
    "measurement": ParameterSpec("joints", "contact rows: full (normal + tangents) or normal",
                                 "enum"),
    "sigma_contact_m": _pos("joints", "std of a contact's normal row c_f - c_o = 0 (m)"),
    "sigma_tangent_m": _pos("joints", "std of a contact's tangential rows, full only (m)"),
    "contact_depth_m": _nonneg("joints", "depth a touching link sits in the object (m)"),
    "touch_distance_m": _nonneg("joints", "gap below which a link counts as touching (m)"),
    "gate_nis": _pos("joints", "Mahalanobis gate per kinematic contact (NIS)"),
    "max_distance_m": _pos("joints", "GJK candidate pairs within this distance (m)"),
    "contact_noise_period_s": _pos(
        "joints", "contact noise holds per this interval (s); null: per update", optional=True),
    "sigma_torque_contact_m": _pos("torque", "std of a torque contact with a gap (m)"),
    "torque_gate_nis": _pos("torque", "Mahalanobis gate per torque contact with a gap (NIS)"),
    "friction_angle_rad": ParameterSpec("torque", "friction cone half-angle (rad)", "float",
                                        low=0.0, low_open=True, high=math.pi / 2),
    "force_threshold_N": _nonneg("torque", "smallest accepted torque-contact force (N)"),
    "torque_nearest_per_chain": ParameterSpec(
        "torque", "only the nearest non-touching candidate per finger is a torque candidate",
        "bool"),
    "torque_kinematic_first": ParameterSpec(
        "torque", "touching links explain the torques first, gaps get the rest", "bool"),
    "iterations": ParameterSpec("update", "most IEKF iterations per fusion step", "int", low=1),
    "iterate_tol_m": _pos("update", "iterate again while an update moves farther (m)"),
    "iterate_tol_rad": _pos("update", "iterate again while an update turns farther (rad)"),
    "iterate_shrink": _pos("update", "an IEKF step longer than the last one times this "
                           "factor stops the iterations; null: no check", optional=True),
    "eig_floor": _nonneg("update", "smallest eigenvalue kept in P (m^2, rad^2)"),
    "pinv_damping": _nonneg("update", "Tikhonov damping of the grasp matrix pseudo-inverse (m^2)"),
    "predict_min_penetration_m": ParameterSpec(
        "prediction", "kinematic contacts drive the prediction deeper than this (m)", "float",
        low=None),
    "predict_min_chains": ParameterSpec(
        "prediction", "fewest touching fingers for a predicted object motion", "int", low=1),
    "predict_max_residual": _nonneg(
        "prediction", "no motion predicted above this unexplained contact-velocity fraction"),
    "sigma_pixel_px": _pos("vision", "std of a feature's pixel, calibration error included (px)"),
    "pixel_gate_nis": _pos("vision", "Mahalanobis gate per feature (NIS, 2 dof)"),
    "sigma_camera_pos_m": _nonneg("vision", "prior std of each camera's calibrated position "
                                  "per axis, estimated online (m); 0: taken as exact"),
    "sigma_camera_rot_rad": _nonneg("vision", "prior std of each camera's calibrated rotation "
                                    "per axis, estimated online (rad); 0: taken as exact"),
    "min_features_per_image": ParameterSpec(
        "vision", "fewest features left after the gate for an image to be fused", "int", low=1),
    "future_tolerance_s": _nonneg(
        "vision", "features stamped later than the newest joint state by more: rejected (s)"),
    "update_rate_hz": _pos("stepping", "fusion rate (Hz); null: every joint state",
                           optional=True),
    "history_s": _pos("stepping", "how long state snapshots are kept for rollback (s)"),
}
