"""Every message graspstate exchanges, defined once (msgspec Structs, msgpack on the wire).

Conventions (see :mod:`graspstate.common.frames`): poses are in the palm frame P unless the field
name says otherwise; SI units; quaternions ``(w, x, y, z)``; arrays are flat lists in row-major
order with their shape given by other fields. Every message carries ``stamp_ns`` (sensor time on
the robot's clock, ns), ``seq`` (per-publisher counter) and ``schema_version``.

Decoding is strict: a wrong type, a wrong length, a non-finite number where one is not allowed, a
missing or unknown field, or an unknown schema version raise :class:`MessageError`, whose text
names the message type and the field. The JSON Schemas in ``schemas/`` are generated from these
definitions (``python -m graspstate.common.schemas``); a test fails when they drift.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, TypeVar

import msgspec

SCHEMA_VERSION = 1


class MessageError(ValueError):
    """A message could not be decoded or is invalid; the text names the type and field."""


def _finite(name: str, values: Sequence[float]) -> None:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"field `{name}`[{i}] is {v}, expected a finite number")


def _length(name: str, values: Sequence[object], n: int) -> None:
    if len(values) != n:
        raise ValueError(f"field `{name}` has {len(values)} elements, expected {n}")


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Fields every message has."""

    stamp_ns: int
    seq: int = 0
    schema_version: int = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(
                f"field `schema_version` is {self.schema_version}, this build reads {SCHEMA_VERSION}"
            )
        if self.stamp_ns < 0:
            raise ValueError(f"field `stamp_ns` is {self.stamp_ns}, expected >= 0")
        if self.seq < 0:
            raise ValueError(f"field `seq` is {self.seq}, expected >= 0")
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
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"fields `width`/`height` are {self.width}x{self.height}, expected > 0")
        raw = {"rgb8": 3, "mono8": 1}.get(self.encoding)
        if raw is not None and len(self.data) != raw * self.width * self.height:
            raise ValueError(
                f"field `data` has {len(self.data)} bytes, expected {raw * self.width * self.height}"
                f" for {self.encoding} {self.width}x{self.height}"
            )


class CameraInfo(Message, tag="CameraInfo"):
    """Pinhole intrinsics ``K`` (3x3 row-major, px) and the camera pose ``X_PC`` in P."""

    width: int
    height: int
    K: list[float]
    X_PC: Pose
    distortion: list[float] = []

    def check(self) -> None:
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
        for name in ("c_o_P", "c_f_P", "normal_P"):
            _length(name, getattr(self, name), 3)
            _finite(name, getattr(self, name))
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


class TorqueContacts(Message, tag="TorqueContacts"):
    """Candidates that the measured torques make contacts: inside the friction cone, above the
    force threshold; ``force_N`` set on each."""

    contacts: list[Contact]


class FeatureSet(Message, tag="FeatureSet"):
    """2-D/3-D correspondences from one image (stamped at the image's capture time): pixels
    ``pixels_px`` (N x 2) and object points ``points_O`` (N x 3, m)."""

    source: Literal["apriltag", "extracted"]
    pixels_px: list[float]
    points_O: list[float]
    sigma_px: float = 1.0

    def check(self) -> None:
        n = len(self.pixels_px) // 2
        if len(self.pixels_px) % 2:
            raise ValueError(f"field `pixels_px` has {len(self.pixels_px)} elements, not N x 2")
        _length("points_O", self.points_O, 3 * n)
        _finite("pixels_px", self.pixels_px)
        _finite("points_O", self.points_O)
        if not (math.isfinite(self.sigma_px) and self.sigma_px > 0.0):
            raise ValueError(f"field `sigma_px` is {self.sigma_px}, expected > 0")


class GraspEstimate(Message, tag="GraspEstimate"):
    """The estimated grasp state: object pose ``X_PO``, the 6x6 covariance of its error
    ``(dp, dtheta)`` (m, rad; see frames), joint biases (rad) with their standard deviations, the
    contacts used in the last update, and health flags (e.g. ``"no_contacts"``)."""

    mode: str
    X_PO: Pose
    pose_covariance: list[float]
    bias_rad: list[float]
    bias_std_rad: list[float]
    contacts: list[Contact] = []
    flags: list[str] = []

    def check(self) -> None:
        _length("pose_covariance", self.pose_covariance, 36)
        _finite("pose_covariance", self.pose_covariance)
        _length("bias_std_rad", self.bias_std_rad, len(self.bias_rad))
        _finite("bias_rad", self.bias_rad)
        _finite("bias_std_rad", self.bias_std_rad)


class GroundTruth(Message, tag="GroundTruth"):
    """Simulator truth, for evaluation only: object pose in P, true joint positions and biases
    (rad), and the links touching the object."""

    X_PO: Pose
    q_true_rad: list[float]
    bias_rad: list[float]
    contact_links: list[str] = []

    def check(self) -> None:
        _length("bias_rad", self.bias_rad, len(self.q_true_rad))
        _finite("q_true_rad", self.q_true_rad)
        _finite("bias_rad", self.bias_rad)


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
        _finite("sigma", [self.sigma_pos_m, self.sigma_rot_rad, self.sigma_bias_rad])
        for name in ("sigma_pos_m", "sigma_rot_rad", "sigma_bias_rad"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"field `{name}` is {getattr(self, name)}, expected > 0")


MESSAGE_TYPES: tuple[type[Message], ...] = (
    JointState, Image, CameraInfo, ContactSet, TorqueContacts, FeatureSet, GraspEstimate,
    GroundTruth, SceneInit,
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
    "sim/ground_truth": GroundTruth,
}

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
    for suffix, kind in KEYS.items():
        if key == suffix or key.endswith("/" + suffix):
            return kind
    raise MessageError(f"no message type is defined for key `{key}`")
