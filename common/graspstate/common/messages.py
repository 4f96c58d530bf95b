"""Every message graspstate exchanges, defined once (msgspec Structs, msgpack on the wire).

Conventions (see :mod:`graspstate.common.frames`): poses are in the palm frame P unless the field
name says otherwise; SI units; quaternions ``(w, x, y, z)``; arrays are flat lists in row-major
order with their shape given by other fields. Every message carries ``stamp_ns`` (sensor time on
the robot's clock, ns), ``seq`` (per-publisher counter) and ``schema_version``.

Decoding is strict: a wrong type, a wrong length, a non-finite number where one is not allowed, a
missing or unknown field, or a schema version this build does not read raise
:class:`MessageError`, whose text names the message type and the field. The JSON Schemas in
``schemas/`` are generated from these definitions (``python -m graspstate.common.schemas``); a
test fails when they drift.

Versions: every change of a definition raises :data:`SCHEMA_VERSION` (``schemas/versions.json``
holds each published version's fingerprint, and the drift check fails when the definitions
change under a published number). A build reads the versions from
:data:`OLDEST_READ_SCHEMA_VERSION` to its own, so recordings and services of an older build stay
readable as long as what was added has a default; a message from a newer build is refused with
both numbers in the text (not with its first unknown field), which is what a robot PC and a
vision PC running different builds need to hear.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal, TypeVar

import msgspec
import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import frames

SCHEMA_VERSION = 3  # what this build writes; 1: every build before 2026-12-23
OLDEST_READ_SCHEMA_VERSION = 1  # the oldest version this build reads


_NUMBER_TYPES = frozenset((float, int))  # exact types: bool and numpy scalars are not numbers here


class MessageError(ValueError):
    """A message could not be decoded or is invalid; the text names the type and field."""


def _finite(name: str, values: Sequence[float]) -> None:
    # Fast path (this runs for every message, hundreds of numbers each): the distinct element
    # types, then one sum, which is finite only if every element is (inf and nan propagate).
    # The type test matters for messages built in Python (msgspec checks types only when
    # decoding): a bool or a numpy scalar would encode wrongly or not at all.
    kinds = set(map(type, values))
    if kinds <= _NUMBER_TYPES:
        try:
            if math.isfinite(sum(values, 0.0)):
                return
        except OverflowError:  # an int beyond float range: the loop below names it
            pass
    for i, v in enumerate(values):
        if type(v) not in _NUMBER_TYPES:
            raise ValueError(f"field `{name}`[{i}] is {v!r} ({type(v).__name__}), expected a "
                             "float (numpy scalars do not encode: use .tolist() or float())")
        try:
            finite = math.isfinite(v)
        except OverflowError:
            finite = False
        if not finite:
            raise ValueError(f"field `{name}`[{i}] is {v}, expected a finite number")


def _int(name: str, value: object, minimum: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"field `{name}` is {value!r}, expected an integer")
    if value < minimum:
        raise ValueError(f"field `{name}` is {value}, expected >= {minimum}")


def _choice(name: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"field `{name}` is {value!r}, expected one of {', '.join(allowed)}")


def _length(name: str, values: Sequence[object], n: int) -> None:
    if len(values) != n:
        raise ValueError(f"field `{name}` has {len(values)} elements, expected {n}")


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Fields every message has."""

    stamp_ns: int
    seq: int = 0
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        v = self.schema_version
        number = isinstance(v, int) and not isinstance(v, bool)
        if not (number and OLDEST_READ_SCHEMA_VERSION <= v <= SCHEMA_VERSION):
            newer = " (the sender runs a newer build)" if number and v > SCHEMA_VERSION else ""
            raise ValueError(f"field `schema_version` is {v!r}, this build reads "
                             f"{OLDEST_READ_SCHEMA_VERSION} to {SCHEMA_VERSION}{newer}")
        # stamp_ns must fit MCAP's uint64 log time; int64 keeps it safe for numpy as well.
        _int("stamp_ns", self.stamp_ns)
        if self.stamp_ns >= 1 << 63:
            raise ValueError(f"field `stamp_ns` is {self.stamp_ns}, expected < 2**63")
        _int("seq", self.seq)
        self.check()

    def check(self) -> None:
        """Shape and value checks of the subclass (raise ValueError naming the field)."""


class Pose(msgspec.Struct, forbid_unknown_fields=True):
    """A pose: translation ``p_m`` (3, m) and unit quaternion ``quat_wxyz`` (4)."""

    p_m: list[float]
    quat_wxyz: list[float]

    def __post_init__(self) -> None:
        _length("p_m", self.p_m, 3)
        _length("quat_wxyz", self.quat_wxyz, 4)
        _finite("p_m", self.p_m)
        _finite("quat_wxyz", self.quat_wxyz)
        norm = math.sqrt(sum(v * v for v in self.quat_wxyz))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"field `quat_wxyz` has norm {norm:.9f}, expected a unit quaternion")

    @classmethod
    def from_matrix(cls, X_AB: ArrayLike) -> Pose:
        """The pose of the homogeneous transform ``X_AB`` (4, 4)."""
        X = np.asarray(X_AB, dtype=float)
        return cls(p_m=X[:3, 3].tolist(),
                   quat_wxyz=frames.quat_wxyz_from_matrix(X[:3, :3]).tolist())

    def matrix(self) -> NDArray[np.float64]:
        """This pose as a homogeneous transform (4, 4)."""
        return frames.pose(frames.matrix_from_quat_wxyz(self.quat_wxyz), self.p_m)


class JointState(Message, tag="JointState"):
    """Measured joint positions (rad) and, if the hand has them, torques (N m), in URDF order."""

    names: list[str]
    q_rad: list[float]
    tau_Nm: list[float] | None = None

    def check(self) -> None:
        _length("q_rad", self.q_rad, len(self.names))
        _finite("q_rad", self.q_rad)
        if self.tau_Nm is not None:
            _length("tau_Nm", self.tau_Nm, len(self.names))
            _finite("tau_Nm", self.tau_Nm)


class Image(Message, tag="Image"):
    """A camera image stamped at capture; ``data`` is encoded as ``encoding`` says."""

    width: int
    height: int
    encoding: Literal["jpeg", "png", "rgb8", "mono8"]
    data: bytes

    def check(self) -> None:
        _int("width", self.width, 1)
        _int("height", self.height, 1)
        _choice("encoding", self.encoding, ("jpeg", "png", "rgb8", "mono8"))
        if not isinstance(self.data, bytes):
            raise ValueError(f"field `data` is a {type(self.data).__name__}, expected bytes")
        if not self.data:
            raise ValueError("field `data` is empty")
        raw = {"rgb8": 3, "mono8": 1}.get(self.encoding)
        if raw is not None and len(self.data) != raw * self.width * self.height:
            raise ValueError(
                f"field `data` has {len(self.data)} bytes,"
                f" expected {raw * self.width * self.height} for {self.encoding}"
                f" {self.width}x{self.height}"
            )


class CameraInfo(Message, tag="CameraInfo"):
    """Pinhole intrinsics ``K`` (3x3 row-major, px) and the camera pose ``X_PC`` in P."""

    width: int
    height: int
    K: list[float]
    X_PC: Pose
    distortion: list[float] = []

    def check(self) -> None:
        _int("width", self.width, 1)
        _int("height", self.height, 1)
        _length("K", self.K, 9)
        _finite("K", self.K)
        _finite("distortion", self.distortion)


class Contact(msgspec.Struct, forbid_unknown_fields=True):
    """One link-object pair: nearest points ``c_o``, ``c_f`` in P (m), signed distance (m,
    negative = penetration), unit ``normal_P`` from object to link, and optionally the link's
    point Jacobian at ``c_f`` (3 x nq, row-major, ``LOCAL_WORLD_ALIGNED``) and the force (N) the
    link applies to the object."""

    link: str
    piece: int
    c_o_P: list[float]
    c_f_P: list[float]
    normal_P: list[float]
    distance_m: float
    jacobian: list[float] = []
    force_N: list[float] | None = None

    def __post_init__(self) -> None:
        _int("piece", self.piece)
        for name in ("c_o_P", "c_f_P", "normal_P"):
            _length(name, getattr(self, name), 3)
            _finite(name, getattr(self, name))
        norm = math.sqrt(sum(v * v for v in self.normal_P))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"field `normal_P` has norm {norm:.9f}, expected a unit vector")
        _finite("distance_m", [self.distance_m])
        if len(self.jacobian) % 3:
            raise ValueError(f"field `jacobian` has {len(self.jacobian)} elements, not 3 x nq")
        _finite("jacobian", self.jacobian)
        if self.force_N is not None:
            _length("force_N", self.force_N, 3)
            _finite("force_N", self.force_N)


class ContactSet(Message, tag="ContactSet"):
    """Candidate contacts at one state (the kinematics service's answer)."""

    contacts: list[Contact]
    nq: int = 0

    def check(self) -> None:
        _int("nq", self.nq)
        for i, c in enumerate(self.contacts):
            if c.jacobian and len(c.jacobian) != 3 * self.nq:
                raise ValueError(
                    f"field `contacts`[{i}].`jacobian` has {len(c.jacobian)} elements,"
                    f" expected 3 x nq = {3 * self.nq}"
                )


class TorqueContacts(Message, tag="TorqueContacts"):
    """Candidates that the measured torques make contacts: inside the friction cone, above the
    force threshold; ``force_N`` set on each."""

    contacts: list[Contact]

    def check(self) -> None:
        for i, c in enumerate(self.contacts):
            if c.force_N is None:
                raise ValueError(f"field `contacts`[{i}].`force_N` is missing")


class FeatureSet(Message, tag="FeatureSet"):
    """2-D/3-D correspondences from one image (stamped at the image's capture time): pixels
    ``pixels_px`` (N x 2) and object points ``points_O`` (N x 3, m)."""

    source: Literal["apriltag", "extracted"]
    pixels_px: list[float]
    points_O: list[float]
    sigma_px: float = 1.0
    # The camera that saw them: its image key without the last chunk (``graspstate/camera``);
    # fusion pairs it with that camera's latest CameraInfo. Empty: the only camera.
    camera: str = ""

    def check(self) -> None:
        _choice("source", self.source, ("apriltag", "extracted"))
        n = len(self.pixels_px) // 2
        if len(self.pixels_px) % 2:
            raise ValueError(f"field `pixels_px` has {len(self.pixels_px)} elements, not N x 2")
        _length("points_O", self.points_O, 3 * n)
        _finite("pixels_px", self.pixels_px)
        _finite("points_O", self.points_O)
        _finite("sigma_px", [self.sigma_px])
        if self.sigma_px <= 0.0:
            raise ValueError(f"field `sigma_px` is {self.sigma_px}, expected > 0")


HEALTH_STATES = ("ok", "degraded", "lost")
# ContactQuery.keep: the values of graspstate.common.estimation.contacts.Keep (tested equal)
CANDIDATE_KEEP = ("all", "finger_nearest", "touching")


class GraspEstimate(Message, tag="GraspEstimate"):
    """The estimated grasp state: object pose ``X_PO``, the 6x6 covariance of its error
    ``(dp, dtheta)`` (m, rad; see frames), joint biases (rad) with their standard deviations, the
    contacts used in the last update, and flags: ``initial`` (the first step), ``predicted`` (no
    update at this joint state), ``interim`` (published while the fusion step of this stamp, or
    of an earlier one, was still running: a later estimate of the same stamp replaces it),
    ``corrected`` (replaces an estimate already published for this stamp: after an interim one,
    or re-run by a late feature set's rollback), ``gated``, ``no_contacts``, ``no_torque``.
    For each stamp the last estimate published is the one to use."""

    mode: str
    X_PO: Pose
    pose_covariance: list[float]
    bias_rad: list[float]
    bias_std_rad: list[float]
    contacts: list[Contact] = []
    flags: list[str] = []
    # Innovation consistency over the last second (graspstate.common.estimation.health):
    # "ok" | "degraded" | "lost"; the summed NIS per degree of freedom (1 = consistent) and the
    # value above which the state is "degraded".
    health: str = "ok"
    nis_ratio: float = 0.0
    nis_bound: float = 0.0
    # Visual features fused and left out by the gate over the same second (camera modes).
    features_fused: int = 0
    features_gated: int = 0
    # Feature sets fused since the run's SceneInit (camera modes; 0: vision has not contributed).
    feature_sets_fused: int = 0

    def check(self) -> None:
        _choice("health", self.health, HEALTH_STATES)
        _int("features_fused", self.features_fused, 0)
        _int("features_gated", self.features_gated, 0)
        _int("feature_sets_fused", self.feature_sets_fused, 0)
        _finite("nis_ratio", [self.nis_ratio])
        _finite("nis_bound", [self.nis_bound])
        _length("pose_covariance", self.pose_covariance, 36)
        _finite("pose_covariance", self.pose_covariance)
        c = self.pose_covariance
        tol = 1e-9 * max(max(c), -min(c))  # builtins, not a generator: this runs per message
        for i in range(6):
            if c[7 * i] < 0.0:
                raise ValueError(f"field `pose_covariance`[{7 * i}] (diagonal) is {c[7 * i]}, "
                                 f"expected >= 0")
            for j in range(i + 1, 6):
                if abs(c[6 * i + j] - c[6 * j + i]) > tol:
                    raise ValueError(f"field `pose_covariance` is not symmetric at ({i}, {j})")
        _length("bias_std_rad", self.bias_std_rad, len(self.bias_rad))
        _finite("bias_rad", self.bias_rad)
        _finite("bias_std_rad", self.bias_std_rad)
        if self.bias_std_rad and min(self.bias_std_rad) < 0.0:
            raise ValueError("field `bias_std_rad` has a negative standard deviation")


class GroundTruth(Message, tag="GroundTruth"):
    """Simulator truth, for evaluation only: object pose in P, true joint positions and biases
    (rad), the links touching the object, and (if known) the true joint torques (N m)."""

    X_PO: Pose
    q_true_rad: list[float]
    bias_rad: list[float]
    contact_links: list[str] = []
    tau_true_Nm: list[float] = []

    def check(self) -> None:
        _length("bias_rad", self.bias_rad, len(self.q_true_rad))
        _finite("q_true_rad", self.q_true_rad)
        _finite("bias_rad", self.bias_rad)
        if self.tau_true_Nm:
            _length("tau_true_Nm", self.tau_true_Nm, len(self.q_true_rad))
            _finite("tau_true_Nm", self.tau_true_Nm)


class RunTruth(Message, tag="RunTruth"):
    """Simulator truth about one run, once at its start (evaluation only): what differs between
    the simulated world and what the estimator is told (see ``graspstate.services.sim.realism``).

    Variant (the true motion): the object's start moved by ``placement_dxy_m`` (2, m, in the
    world's table plane) and turned by ``placement_yaw_rad`` about the vertical; the closing
    phase played ``closing_speed_factor`` times as fast; the in-hand motion scaled by
    ``motion_amplitude_factor`` and played over ``motion_timing_factor`` times its time; joint
    targets offset by ``posture_offset_rad`` (per joint, JointState order).

    Realism (``realism`` names the level): the simulated object is the model's points ``x``
    mapped to ``diag(object_scale) x + d(x)``, ``d`` a smooth field of RMS ``object_shape_rms_m``
    over the model's vertices (``object_shape_field``: 3 wave vectors (1/m, rows) then 3 phases
    (rad) and the amplitude (m)); each hand link origin moved by ``link_length_error_m`` (per
    joint, m, along the joint's offset from its parent); the joints are elastic with stiffness
    ``joint_stiffness_Nm_per_rad`` (0: rigid), so the encoder reads ``q + tau / k``; encoders
    quantised to ``encoder_step_rad`` (0: none); torque sensors off by ``torque_offset_Nm`` (per
    joint) plus white noise ``torque_noise_Nm``; the camera pose in CameraInfo is the true one
    times ``camera_pose_error`` (``X_PC_reported = X_PC_true X_err``); images with exposure gain
    ``1 + a sin(2 pi t / T + phi)`` (``exposure_gain_wave``: a, T (s), phi (rad)), pixel noise
    ``pixel_noise`` (grey levels) and JPEG quality ``jpeg_quality``; ``appearance_json`` lists
    what the scene carries that the models do not (object print, table texture, distractor);
    ``events_json`` the disturbances injected (e.g. a slip of the object in the grasp);
    ``tag_X_OT`` where the simulated object's tags really are (in O, the model's tag order).
    """

    scenario: str
    variant: int
    seed: int
    realism: str
    placement_dxy_m: list[float]
    placement_yaw_rad: float
    closing_speed_factor: float
    motion_amplitude_factor: float
    motion_timing_factor: float
    posture_offset_rad: list[float]
    object_scale: list[float]
    object_shape_field: list[float]
    object_shape_rms_m: float
    link_length_error_m: list[float]
    joint_stiffness_Nm_per_rad: float
    encoder_step_rad: float
    torque_offset_Nm: list[float]
    torque_noise_Nm: float
    camera_pose_error: Pose
    exposure_gain_wave: list[float]
    pixel_noise: float
    jpeg_quality: int
    appearance_json: str = "{}"
    events_json: str = "[]"
    tag_X_OT: list[Pose] = []  # the simulated tags' poses in O (model order), after the mismatch

    def check(self) -> None:
        _int("variant", self.variant)
        _int("seed", self.seed)
        _length("placement_dxy_m", self.placement_dxy_m, 2)
        _length("object_scale", self.object_scale, 3)
        _length("object_shape_field", self.object_shape_field, 13)
        _length("exposure_gain_wave", self.exposure_gain_wave, 3)
        _length("link_length_error_m", self.link_length_error_m, len(self.posture_offset_rad))
        _length("torque_offset_Nm", self.torque_offset_Nm, len(self.posture_offset_rad))
        for name in ("placement_dxy_m", "posture_offset_rad", "object_scale", "object_shape_field",
                     "link_length_error_m", "torque_offset_Nm", "exposure_gain_wave"):
            _finite(name, getattr(self, name))
        for name in ("placement_yaw_rad", "closing_speed_factor", "motion_amplitude_factor",
                     "motion_timing_factor", "object_shape_rms_m", "joint_stiffness_Nm_per_rad",
                     "encoder_step_rad", "torque_noise_Nm", "pixel_noise"):
            _finite(name, [getattr(self, name)])
        _int("jpeg_quality", self.jpeg_quality, 1)


class SceneInit(Message, tag="SceneInit"):
    """What the estimator is told before it starts: model ids, the initial estimate of the object
    pose in P and its standard deviations (m, rad), and the joint-bias standard deviation (rad)."""

    scenario: str
    hand_model: str
    object_model: str
    joint_names: list[str]
    X_PO_init: Pose
    sigma_pos_m: float
    sigma_rot_rad: float
    sigma_bias_rad: float

    def check(self) -> None:
        for name in ("sigma_pos_m", "sigma_rot_rad", "sigma_bias_rad"):
            _finite(name, [getattr(self, name)])
            if getattr(self, name) <= 0.0:
                raise ValueError(f"field `{name}` is {getattr(self, name)}, expected > 0")


def _pose_matrix(name: str, values: Sequence[float]) -> None:
    _length(name, values, 16)
    _finite(name, values)
    if list(values[12:]) != [0.0, 0.0, 0.0, 1.0]:
        raise ValueError(f"field `{name}` last row is {list(values[12:])}, expected [0, 0, 0, 1]")


# --- queries between the pipeline's processes (request and reply payloads) ---------------------
# Poses in queries are 4x4 matrices (16 floats, row-major), not quaternions, so that a query
# carries the estimator's float64 state bit for bit and a remote answer equals the in-process one.

class CandidateArrays(msgspec.Struct, forbid_unknown_fields=True):
    """n contact candidates as flat row-major arrays (the compact form of :class:`Contact` that
    queries carry): link names, piece indices, ``c_o_P``, ``c_f_P``, ``normal_P`` (n x 3, m and
    unit), ``distance_m`` (n, m, negative = penetration), ``jacobian`` (n x 3 x nq, the link's
    point Jacobian at ``c_f``, ``LOCAL_WORLD_ALIGNED``)."""

    nq: int
    links: list[str]
    pieces: list[int]
    c_o_P: list[float]
    c_f_P: list[float]
    normal_P: list[float]
    distance_m: list[float]
    jacobian: list[float]

    def __post_init__(self) -> None:
        n = len(self.links)
        _int("nq", self.nq)
        _length("pieces", self.pieces, n)
        for name in ("c_o_P", "c_f_P", "normal_P"):
            _length(name, getattr(self, name), 3 * n)
            _finite(name, getattr(self, name))
        _length("distance_m", self.distance_m, n)
        _finite("distance_m", self.distance_m)
        _length("jacobian", self.jacobian, 3 * n * self.nq)
        _finite("jacobian", self.jacobian)
        if n:
            norms = np.linalg.norm(np.asarray(self.normal_P).reshape(n, 3), axis=1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-6)
            if len(bad):
                raise ValueError(f"field `normal_P` row {int(bad[0])} has norm "
                                 f"{norms[bad[0]]:.9f}, expected a unit vector")


class CandidateSet(Message, tag="CandidateSet"):
    """Kinematics' answer to a :class:`ContactQuery`: the candidates at the queried state."""

    candidates: CandidateArrays


class ContactQuery(Message, tag="ContactQuery"):
    """Fusion asks kinematics for the contact candidates at a state: object pose ``X_PO`` in P
    (4x4 row-major), bias-corrected joints ``q_rad`` (hand order), the hand and object model ids
    (as in :class:`SceneInit`), the candidate distance bound (m), and which candidates it uses
    (``keep``: ``all``, ``finger_nearest`` or ``touching``, with ``d < touch_distance_m`` (m)
    touching; :class:`~graspstate.common.estimation.contacts.Keep`).
    Reply: :class:`CandidateSet`."""

    hand_model: str
    object_model: str
    X_PO: list[float]
    q_rad: list[float]
    max_distance_m: float
    keep: str = "all"
    touch_distance_m: float = 0.0

    def check(self) -> None:
        _pose_matrix("X_PO", self.X_PO)
        _finite("q_rad", self.q_rad)
        _finite("max_distance_m", [self.max_distance_m])
        if self.max_distance_m < 0.0:
            raise ValueError(f"field `max_distance_m` is {self.max_distance_m}, expected >= 0")
        _choice("keep", self.keep, CANDIDATE_KEEP)
        _finite("touch_distance_m", [self.touch_distance_m])
        if self.touch_distance_m < 0.0:
            raise ValueError(f"field `touch_distance_m` is {self.touch_distance_m}, "
                             "expected >= 0")


class TorqueQuery(Message, tag="TorqueQuery"):
    """Fusion asks torque which candidates the measured torques ``tau_Nm`` (N m, hand order) make
    contacts, with the parameters that decide it (friction cone half-angle, rad; force, N; the
    pseudo-inverse's ``rcond``; only the nearest candidate with a gap per finger; the distance
    below which a candidate touches, m; whether touching candidates explain the torques first:
    :class:`~graspstate.common.estimation.torque.TorqueConfig`).
    Reply: :class:`TorqueForces`."""

    hand_model: str
    candidates: CandidateArrays
    tau_Nm: list[float]
    friction_angle_rad: float
    force_threshold_N: float
    rcond: float
    nearest_per_chain: bool = True
    touch_distance_m: float = 0.0
    kinematic_first: bool = True

    def check(self) -> None:
        _finite("tau_Nm", self.tau_Nm)
        for name in ("friction_angle_rad", "force_threshold_N", "rcond", "touch_distance_m"):
            _finite(name, [getattr(self, name)])
        if self.candidates.nq != len(self.tau_Nm):
            raise ValueError(f"field `candidates`.`nq` is {self.candidates.nq}, but `tau_Nm` has "
                             f"{len(self.tau_Nm)} joints")


class TorqueForces(Message, tag="TorqueForces"):
    """Torque's answer: per queried candidate, whether it is a torque contact (``accepted``) and
    the force the link applies to the object (``forces_N``, n x 3, N, in P)."""

    accepted: list[bool]
    forces_N: list[float]

    def check(self) -> None:
        _length("forces_N", self.forces_N, 3 * len(self.accepted))
        _finite("forces_N", self.forces_N)


class FeatureSetRef(msgspec.Struct, forbid_unknown_fields=True):
    """Names one published :class:`FeatureSet`: its source, camera and capture stamp (ns)."""

    source: str
    camera: str
    stamp_ns: int

    def __post_init__(self) -> None:
        _int("stamp_ns", self.stamp_ns)


class ViewQuery(Message, tag="ViewQuery"):
    """Vision asks fusion what to render for an image captured at ``stamp_ns``. Reply:
    :class:`EstimateView`. ``after``: the last feature set of each source the asking stage
    published in this run; fusion answers once it has them (those of the sources it fuses) and
    its joint states have reached ``stamp_ns``, so that the view does not depend on timing."""

    after: list[FeatureSetRef] = []


class EstimateView(Message, tag="EstimateView"):
    """Fusion's answer to a :class:`ViewQuery`: the estimate in force at ``stamp_ns`` (object pose
    ``X_PO`` in P, 4x4 row-major, and the bias-corrected joints ``q_rad``) of filter ``mode``;
    ``found`` is false (and the arrays empty) when ``stamp_ns`` is older than fusion's history or
    before its first joint state."""

    mode: str
    found: bool
    X_PO: list[float] = []
    q_rad: list[float] = []

    def check(self) -> None:
        if self.found:
            _pose_matrix("X_PO", self.X_PO)
            _finite("q_rad", self.q_rad)


# --- what every service says about itself -------------------------------------------------------

SERVICE_STATES = ("starting", "running", "stopping")


class Progress(Message, tag="Progress"):
    """How many inputs of each key a service has handled (done or rejected), published after each
    one on ``NS/progress/<node>``; ``stamp_ns`` is the last handled input's stamp. A player paced
    by the pipeline waits on it, so that a replay as fast as possible drops nothing."""

    node: str
    handled: dict[str, int]


class ServiceStatus(Message, tag="ServiceStatus"):
    """A service's counters, once a second on ``NS/status/<node>`` (``stamp_ns``: the host's wall
    clock, ns since the epoch, not sensor time): inputs and outputs per key, rejected inputs per
    reason, the handling latency from receipt to output over the last second (median, p99, ms),
    the inputs waiting, the input rate (Hz, last second)."""

    service: str
    node: str
    host: str
    pid: int
    state: str
    uptime_s: float
    received: dict[str, int]
    sent: dict[str, int]
    rejected: dict[str, int]
    latency_median_ms: float
    latency_p99_ms: float
    queue_depth: int
    rate_hz: float

    def check(self) -> None:
        _choice("state", self.state, SERVICE_STATES)
        _int("pid", self.pid)
        _int("queue_depth", self.queue_depth)
        for name in ("uptime_s", "latency_median_ms", "latency_p99_ms", "rate_hz"):
            _finite(name, [getattr(self, name)])


MESSAGE_TYPES: tuple[type[Message], ...] = (
    JointState, Image, CameraInfo, ContactSet, TorqueContacts, FeatureSet, GraspEstimate,
    GroundTruth, RunTruth, SceneInit, ContactQuery, CandidateSet, TorqueQuery, TorqueForces,
    ViewQuery, EstimateView, Progress, ServiceStatus,
)

# Key (below the namespace) -> message type on it. One type per key.
KEYS: dict[str, type[Message]] = {
    "scene/init": SceneInit,
    "hand/joint_state": JointState,
    "camera/image": Image,
    "camera/info": CameraInfo,
    "kinematics/contacts": ContactSet,
    "torque/contacts": TorqueContacts,
    "vision/features": FeatureSet,
    "fusion/estimate": GraspEstimate,
}

# Keys whose last chunk names the node: ``NS/status/<node>``, ``NS/progress/<node>``.
NODE_KEYS: dict[str, type[Message]] = {
    "status": ServiceStatus,
    "progress": Progress,
}

# Queryables below the namespace: suffix -> (request payload, reply payload).
QUERIES: dict[str, tuple[type[Message], type[Message]]] = {
    "kinematics/query": (ContactQuery, CandidateSet),
    "torque/query": (TorqueQuery, TorqueForces),
    "fusion/view": (ViewQuery, EstimateView),
}

# Simulator truth lives on ``truth/<namespace>/<suffix>``: outside the namespace, so that no
# estimator-side subscription such as ``graspstate/**`` can receive it by a wildcard. Only
# evaluation reads it; the player publishes it only when asked (``--with-ground-truth``).
TRUTH_ROOT = "truth"
TRUTH_KEYS: dict[str, type[Message]] = {
    "ground_truth": GroundTruth,
    "run": RunTruth,
}


def truth_key(namespace: str, suffix: str) -> str:
    """The full truth key ``truth/<namespace>/<suffix>`` (``suffix`` one of TRUTH_KEYS)."""
    if suffix not in TRUTH_KEYS:
        raise ValueError(f"no truth key `{suffix}`; expected one of {', '.join(TRUTH_KEYS)}")
    return f"{TRUTH_ROOT}/{namespace}/{suffix}"


def is_truth_key(key: str) -> bool:
    """True for a key of the truth tree (``truth/<namespace>/...``)."""
    return key.startswith(TRUTH_ROOT + "/")


def truth_suffix(key: str) -> str | None:
    """The TRUTH_KEYS suffix of a truth key (``truth/<ns>/ground_truth`` -> ``ground_truth``),
    or None for any other key."""
    if not is_truth_key(key):
        return None
    last = key.rsplit("/", 1)[-1]
    return last if last in TRUTH_KEYS and key.count("/") >= 2 else None

M = TypeVar("M", bound=Message)

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[type, msgspec.msgpack.Decoder] = {}


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg``."""
    return _encoder.encode(msg)


def decode(kind: type[M], data: bytes) -> M:
    """Decode ``data`` as a ``kind`` message; raises :class:`MessageError` naming type and field."""
    dec = _decoders.get(kind)
    if dec is None:
        dec = _decoders[kind] = msgspec.msgpack.Decoder(kind)
    try:
        return dec.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc:
        raise MessageError(f"{kind.__name__}: {exc}") from None


def type_for_key(key: str) -> type[Message]:
    """The message type of a full key such as ``graspstate/hand/joint_state``."""
    truth = truth_suffix(key)
    if truth is not None:
        return TRUTH_KEYS[truth]
    for suffix, kind in KEYS.items():
        if key == suffix or key.endswith("/" + suffix):
            return kind
    chunks = key.split("/")
    if len(chunks) >= 2 and chunks[-2] in NODE_KEYS:
        return NODE_KEYS[chunks[-2]]
    raise MessageError(f"no message type is defined for key `{key}`")


def example(kind: type[M], stamp_ns: int = 1_000_000_000, seq: int = 0) -> M:
    """A small valid ``kind`` message (for tests, schema examples and benchmarks): a two-joint
    hand, a 4x2 image, one contact, one tag corner."""
    pose = Pose(p_m=[0.01, -0.02, 0.08], quat_wxyz=[1.0, 0.0, 0.0, 0.0])
    contact = Contact(
        link="index_distal", piece=0, c_o_P=[0.0, 0.0, 0.05], c_f_P=[0.0, 0.0, 0.051],
        normal_P=[0.0, 0.0, 1.0], distance_m=0.001, jacobian=[0.1] * 6, force_N=[0.0, 0.0, 2.0],
    )
    names = ["j0", "j1"]
    arrays = CandidateArrays(nq=2, links=[contact.link], pieces=[contact.piece],
                             c_o_P=contact.c_o_P, c_f_P=contact.c_f_P, normal_P=contact.normal_P,
                             distance_m=[contact.distance_m], jacobian=contact.jacobian)
    fields: dict[str, dict[str, Any]] = {
        "JointState": {"names": names, "q_rad": [0.1, -0.2], "tau_Nm": [0.01, 0.02]},
        "Image": {"width": 4, "height": 2, "encoding": "rgb8", "data": bytes(range(24))},
        "CameraInfo": {
            "width": 640, "height": 480, "K": [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0],
            "X_PC": pose, "distortion": [0.0] * 5,
        },
        "ContactSet": {"contacts": [contact], "nq": 2},
        "TorqueContacts": {"contacts": [contact]},
        "FeatureSet": {
            "source": "apriltag", "pixels_px": [320.5, 240.25], "points_O": [0.01, 0.0, 0.02],
            "sigma_px": 1.5,
        },
        "GraspEstimate": {
            "mode": "joints", "X_PO": pose,
            "pose_covariance": [1e-4 if i % 7 == 0 else 0.0 for i in range(36)],
            "bias_rad": [0.01, -0.01], "bias_std_rad": [0.05, 0.05], "contacts": [contact],
            "flags": ["no_features"],
        },
        "GroundTruth": {
            "X_PO": pose, "q_true_rad": [0.1, -0.2], "bias_rad": [0.0, 0.01],
            "contact_links": ["index_distal"],
        },
        "RunTruth": {
            "scenario": "ketchup", "variant": 1, "seed": 3, "realism": "paper",
            "placement_dxy_m": [0.004, -0.002], "placement_yaw_rad": 0.1,
            "closing_speed_factor": 1.1, "motion_amplitude_factor": 0.9,
            "motion_timing_factor": 1.2, "posture_offset_rad": [0.01, -0.02],
            "object_scale": [1.01, 0.99, 1.0], "object_shape_field": [10.0] * 9 + [0.0] * 3
            + [0.001], "object_shape_rms_m": 0.0007, "link_length_error_m": [0.0003, -0.0002],
            "joint_stiffness_Nm_per_rad": 60.0, "encoder_step_rad": 0.0015,
            "torque_offset_Nm": [0.01, -0.01], "torque_noise_Nm": 0.02, "camera_pose_error": pose,
            "exposure_gain_wave": [0.1, 7.0, 0.5], "pixel_noise": 2.0, "jpeg_quality": 80,
        },
        "ContactQuery": {
            "hand_model": "graspstate_hand", "object_model": "ketchup",
            "X_PO": pose.matrix().ravel().tolist(), "q_rad": [0.1, -0.2], "max_distance_m": 0.01,
        },
        "CandidateSet": {"candidates": arrays},
        "TorqueQuery": {
            "hand_model": "graspstate_hand", "candidates": arrays, "tau_Nm": [0.01, 0.02],
            "friction_angle_rad": 0.785, "force_threshold_N": 5.0, "rcond": 1e-3,
        },
        "TorqueForces": {"accepted": [True], "forces_N": [0.0, 0.0, 2.0]},
        "ViewQuery": {"after": [FeatureSetRef(source="extracted", camera="graspstate/camera",
                                              stamp_ns=max(0, stamp_ns - 100_000_000))]},
        "EstimateView": {
            "mode": "joints+torque+features", "found": True,
            "X_PO": pose.matrix().ravel().tolist(), "q_rad": [0.1, -0.2],
        },
        "Progress": {"node": "fusion", "handled": {"graspstate/hand/joint_state": 3}},
        "ServiceStatus": {
            "service": "fusion", "node": "fusion", "host": "robot", "pid": 4242,
            "state": "running", "uptime_s": 3.5, "received": {"graspstate/hand/joint_state": 200},
            "sent": {"graspstate/fusion/estimate": 200}, "rejected": {"out_of_order": 1},
            "latency_median_ms": 0.4, "latency_p99_ms": 0.9, "queue_depth": 0, "rate_hz": 200.0,
        },
        "SceneInit": {
            "scenario": "ketchup", "hand_model": "graspstate_hand", "object_model": "ketchup",
            "joint_names": names, "X_PO_init": pose, "sigma_pos_m": 0.02, "sigma_rot_rad": 0.087,
            "sigma_bias_rad": 0.087,
        },
    }
    return kind(stamp_ns=stamp_ns, seq=seq, **fields[kind.__name__])
