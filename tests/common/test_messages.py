"""Messages: round trips, strict rejection naming type and field, robustness to mutated bytes."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import msgspec
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graspstate.common import messages as m

# -- strategies ---------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
small = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
stamps = st.integers(min_value=0, max_value=(1 << 63) - 1)
seqs = st.integers(min_value=0, max_value=(1 << 64) - 1)
names = st.text(min_size=1, max_size=12)


def vec(n: int, elements: st.SearchStrategy[float] = finite) -> st.SearchStrategy[list[float]]:
    return st.lists(elements, min_size=n, max_size=n)


@st.composite
def poses(draw: st.DrawFn) -> m.Pose:
    q = draw(vec(4, st.floats(-1.0, 1.0)).filter(lambda q: math.hypot(*q) > 0.1))
    n = math.sqrt(sum(v * v for v in q))
    return m.Pose(p_m=draw(vec(3, small)), quat_wxyz=[v / n for v in q])


@st.composite
def joint_states(draw: st.DrawFn) -> m.JointState:
    joints = draw(st.lists(names, max_size=20))
    n = len(joints)
    return m.JointState(stamp_ns=draw(stamps), seq=draw(seqs), names=joints, q_rad=draw(vec(n)),
                        tau_Nm=draw(st.none() | vec(n)))


@st.composite
def unit_vectors(draw: st.DrawFn) -> list[float]:
    v = draw(vec(3, st.floats(-1.0, 1.0)).filter(lambda v: math.hypot(*v) > 0.1))
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


@st.composite
def covariances(draw: st.DrawFn) -> list[float]:
    """Symmetric 6x6 with a non-negative diagonal (not necessarily positive definite)."""
    v = draw(vec(36))
    c = [v[6 * min(i, j) + max(i, j)] for i in range(6) for j in range(6)]
    return [abs(x) if k % 7 == 0 else x for k, x in enumerate(c)]


@st.composite
def contacts(draw: st.DrawFn, nq: int) -> m.Contact:
    return m.Contact(link=draw(names), piece=draw(st.integers(0, 1000)), c_o_P=draw(vec(3)),
                     c_f_P=draw(vec(3)), normal_P=draw(unit_vectors()), distance_m=draw(finite),
                     jacobian=draw(st.just([]) | vec(3 * nq)),
                     force_N=draw(st.none() | vec(3)))


@st.composite
def contact_sets(draw: st.DrawFn) -> m.ContactSet:
    nq = draw(st.integers(0, 20))
    return m.ContactSet(stamp_ns=draw(stamps), seq=draw(seqs), nq=nq,
                        contacts=draw(st.lists(contacts(nq), max_size=6)))


@st.composite
def feature_sets(draw: st.DrawFn) -> m.FeatureSet:
    n = draw(st.integers(0, 30))
    return m.FeatureSet(stamp_ns=draw(stamps), seq=draw(seqs),
                        source=draw(st.sampled_from(["apriltag", "extracted"])),
                        pixels_px=draw(vec(2 * n)), points_O=draw(vec(3 * n)),
                        sigma_px=draw(st.floats(min_value=1e-9, max_value=1e9)))


@st.composite
def grasp_estimates(draw: st.DrawFn) -> m.GraspEstimate:
    n = draw(st.integers(0, 20))
    return m.GraspEstimate(
        stamp_ns=draw(stamps), seq=draw(seqs), mode=draw(st.text(max_size=30)), X_PO=draw(poses()),
        pose_covariance=draw(covariances()), bias_rad=draw(vec(n)),
        bias_std_rad=draw(vec(n, st.floats(min_value=0.0, max_value=1e6))),
        contacts=draw(st.lists(contacts(n), max_size=4)),
        flags=draw(st.lists(st.text(), max_size=3)))


GENERATED = [joint_states(), contact_sets(), feature_sets(), grasp_estimates()]


M = TypeVar("M", bound=m.Message)


def round_trip(msg: M) -> M:
    return m.decode(type(msg), m.encode(msg))


# -- round trips ---------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", m.MESSAGE_TYPES, ids=lambda k: k.__name__)
def test_every_type_round_trips(kind: type[m.Message]) -> None:
    msg = m.example(kind, stamp_ns=123_456_789, seq=7)
    back = round_trip(msg)
    assert type(back) is kind and back == msg
    assert m.encode(back) == m.encode(msg)
    assert msgspec.msgpack.decode(m.encode(msg))["type"] == kind.__name__  # tagged on the wire


def test_every_type_has_a_key_and_keys_map_back() -> None:
    queried = {kind for pair in m.QUERIES.values() for kind in pair}
    assert (set(m.KEYS.values()) | set(m.TRUTH_KEYS.values()) | set(m.NODE_KEYS.values())
            | queried) == set(m.MESSAGE_TYPES)
    for prefix, kind in m.NODE_KEYS.items():
        assert m.type_for_key(f"graspstate/{prefix}/fusion-joints") is kind
    with pytest.raises(m.MessageError, match="no message type"):
        m.type_for_key("graspstate/status")  # the node chunk is missing
    for suffix, kind in m.KEYS.items():
        assert m.type_for_key(f"graspstate/{suffix}") is kind
        assert m.type_for_key(f"robot2/ns/{suffix}") is kind
        assert m.type_for_key(suffix) is kind
    for suffix, kind in m.TRUTH_KEYS.items():
        assert m.type_for_key(m.truth_key("graspstate", suffix)) is kind
        assert m.type_for_key(m.truth_key("robot2/ns", suffix)) is kind
    for bad in ("graspstate/xhand/joint_state", "graspstate/hand", "graspstate/health/fusion",
                "graspstate/ground_truth", "ground_truth", "truth/graspstate/estimate"):
        with pytest.raises(m.MessageError, match="no message type"):
            m.type_for_key(bad)


def test_truth_keys_are_outside_the_namespace() -> None:
    # No wildcard subscription over the namespace (`NS/**`) can match a truth key.
    for suffix in m.TRUTH_KEYS:
        key = m.truth_key("graspstate", suffix)
        assert m.is_truth_key(key) and not key.startswith("graspstate/")
        assert zenoh.KeyExpr("graspstate/**").intersects(zenoh.KeyExpr(key)) is False
    assert not m.is_truth_key("graspstate/hand/joint_state")
    with pytest.raises(ValueError, match="no truth key"):
        m.truth_key("graspstate", "estimate")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(GENERATED))
def test_generated_messages_round_trip(msg: m.Message) -> None:
    assert round_trip(msg) == msg


@given(contacts(4))
def test_contact_round_trips_inside_a_set(contact: m.Contact) -> None:
    msg = m.ContactSet(stamp_ns=1, nq=4, contacts=[contact, contact])
    assert round_trip(msg).contacts == [contact, contact]


# -- strict rejection ----------------------------------------------------------------------------

Mutation = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mutation:
    def apply(d: dict[str, Any]) -> None:
        *parents, last = path.split(".")
        for p in parents:
            d = d[int(p)] if isinstance(d, list) else d[p]
        d[last] = value
    return apply


def _delete(field: str) -> Mutation:
    return lambda d: d.pop(field)


NAN, INF = float("nan"), float("inf")
REJECT: list[tuple[type[m.Message], Mutation, str]] = [
    (m.JointState, _set("q_rad", "0.1"), "q_rad"),  # wrong type
    (m.JointState, _set("q_rad", [0.1, True]), "q_rad"),  # bool is not a number
    (m.JointState, _set("stamp_ns", True), "stamp_ns"),  # bool is not an int
    (m.JointState, _set("stamp_ns", 1.5), "stamp_ns"),
    (m.JointState, _set("stamp_ns", -1), "stamp_ns"),
    (m.JointState, _set("stamp_ns", 1 << 63), "stamp_ns"),
    (m.JointState, _set("seq", -3), "seq"),
    (m.JointState, _set("q_rad", [0.1, 0.2, 0.3]), "q_rad"),  # wrong length
    (m.JointState, _set("q_rad", [0.1, NAN]), "q_rad"),
    (m.JointState, _set("tau_Nm", [INF, 0.0]), "tau_Nm"),
    (m.JointState, _delete("q_rad"), "q_rad"),  # missing
    (m.JointState, _set("velocity", [0.0, 0.0]), "velocity"),  # unknown
    (m.JointState, _set("schema_version", m.SCHEMA_VERSION + 1), "schema_version"),
    (m.JointState, _set("schema_version", m.OLDEST_READ_SCHEMA_VERSION - 1), "schema_version"),
    (m.JointState, _set("type", "Image"), "type"),  # another type's tag
    (m.Image, _set("data", b"\x00" * 5), "data"),
    (m.Image, _set("encoding", "bmp"), "encoding"),
    (m.Image, _set("width", 0), "width"),
    (m.CameraInfo, _set("K", [1.0] * 8), "K"),
    (m.CameraInfo, _set("X_PC.p_m", [0.0, NAN, 0.0]), "p_m"),
    (m.CameraInfo, _set("X_PC.extra", 1), "extra"),
    (m.ContactSet, _set("contacts.0.c_o_P", [0.0, 0.0]), "c_o_P"),
    (m.ContactSet, _set("contacts.0.distance_m", NAN), "distance_m"),
    (m.ContactSet, _set("nq", 3), "jacobian"),  # 6 numbers are not 3 x 3
    (m.ContactSet, _set("contacts.0.piece", "zero"), "piece"),
    (m.TorqueContacts, _set("contacts.0.force_N", None), "force_N"),
    (m.FeatureSet, _set("points_O", [0.0] * 4), "points_O"),
    (m.FeatureSet, _set("pixels_px", [1.0, 2.0, 3.0]), "pixels_px"),
    (m.FeatureSet, _set("sigma_px", 0.0), "sigma_px"),
    (m.FeatureSet, _set("source", "sift"), "source"),
    (m.GraspEstimate, _set("pose_covariance", [0.0] * 35), "pose_covariance"),
    (m.GraspEstimate, _set("pose_covariance", [0.0, 1.0] + [0.0] * 34), "pose_covariance"),
    (m.GraspEstimate, _set("pose_covariance", [-1.0] + [0.0] * 35), "pose_covariance"),
    (m.ContactSet, _set("contacts.0.normal_P", [0.0, 0.0, 2.0]), "normal_P"),
    (m.GraspEstimate, _set("X_PO.quat_wxyz", [1.0, 1.0, 0.0, 0.0]), "quat_wxyz"),
    (m.GraspEstimate, _set("bias_std_rad", [0.1, -0.1]), "bias_std_rad"),
    (m.GraspEstimate, _delete("X_PO"), "X_PO"),
    (m.GroundTruth, _set("bias_rad", [0.0]), "bias_rad"),
    (m.SceneInit, _set("sigma_pos_m", NAN), "sigma_pos_m"),
    (m.SceneInit, _set("sigma_rot_rad", -1.0), "sigma_rot_rad"),
]


@pytest.mark.parametrize(("kind", "mutate", "field"), REJECT,
                         ids=[f"{k.__name__}-{f}-{i}" for i, (k, _, f) in enumerate(REJECT)])
def test_invalid_messages_are_rejected_naming_type_and_field(
        kind: type[m.Message], mutate: Mutation, field: str) -> None:
    d = msgspec.to_builtins(m.example(kind), builtin_types=(bytes,))
    m.decode(kind, msgspec.msgpack.encode(d))  # the unmutated form is valid
    mutate(d)
    with pytest.raises(m.MessageError) as err:
        m.decode(kind, msgspec.msgpack.encode(d))
    text = str(err.value)
    assert text.startswith(kind.__name__ + ":") and field in text, text


def test_older_versions_are_read_and_a_newer_one_refused_with_both_numbers() -> None:
    d = msgspec.to_builtins(m.example(m.JointState), builtin_types=(bytes,))
    for v in range(m.OLDEST_READ_SCHEMA_VERSION, m.SCHEMA_VERSION + 1):
        d["schema_version"] = v
        assert m.decode(m.JointState, msgspec.msgpack.encode(d)).schema_version == v
    d["schema_version"] = m.SCHEMA_VERSION + 1
    with pytest.raises(m.MessageError, match="newer build") as err:
        m.decode(m.JointState, msgspec.msgpack.encode(d))
    assert f"{m.OLDEST_READ_SCHEMA_VERSION} to {m.SCHEMA_VERSION}" in str(err.value)
    # what this build writes is its own version
    assert m.example(m.JointState).schema_version == m.SCHEMA_VERSION


@pytest.mark.parametrize("data", [b"", b"\xc1", b"\x93\x01\x02\x03", msgspec.msgpack.encode(5)])
def test_non_messages_are_rejected_naming_the_type(data: bytes) -> None:
    with pytest.raises(m.MessageError, match=r"^JointState: "):
        m.decode(m.JointState, data)


@pytest.mark.parametrize(("make", "field"), [
    (lambda: m.JointState(stamp_ns=True, names=[], q_rad=[]), "stamp_ns"),
    (lambda: m.JointState(stamp_ns=np.int64(3), names=[], q_rad=[]),  # type: ignore[arg-type]
     "stamp_ns"),
    (lambda: m.JointState(stamp_ns=1, names=["a"], q_rad=[np.float64(0.1)]), "q_rad"),
    (lambda: m.JointState(stamp_ns=1, names=["a"], q_rad=[False]), "q_rad"),
    (lambda: m.JointState(stamp_ns=1, names=["a"], q_rad=[10**400]), "q_rad"),
    (lambda: m.ContactSet(stamp_ns=1, contacts=[], nq=-1), "nq"),
    (lambda: m.Pose(p_m=[0.0, 0.0, 0.0], quat_wxyz=[0.5, 0.5, 0.5, 0.4]), "quat_wxyz"),
])
def test_construction_checks_types_that_msgspec_only_checks_when_decoding(
        make: Callable[[], object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make()


def test_large_finite_values_pass_although_their_sum_overflows() -> None:
    msg = m.JointState(stamp_ns=1, names=["a", "b"], q_rad=[1.7e308, 1.7e308])
    assert round_trip(msg) == msg


# -- mutated bytes -------------------------------------------------------------------------------

EXAMPLES = [m.encode(m.example(kind)) for kind in m.MESSAGE_TYPES]


@st.composite
def mutated(draw: st.DrawFn) -> tuple[type[m.Message], bytes]:
    i = draw(st.integers(0, len(EXAMPLES) - 1))
    data = bytearray(EXAMPLES[i])
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "set" and data:
            data[at] = draw(st.integers(0, 255))
        elif op == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=9))
        elif op == "delete":
            del data[at: at + draw(st.integers(1, 9))]
        else:
            del data[at:]
    # sometimes decode as another type than the bytes were written as
    kind = draw(st.sampled_from(m.MESSAGE_TYPES)) if draw(st.booleans()) else m.MESSAGE_TYPES[i]
    return kind, bytes(data)


@settings(max_examples=400, deadline=None)
@given(mutated())
def test_mutated_bytes_decode_to_a_valid_message_or_raise_message_error(
        case: tuple[type[m.Message], bytes]) -> None:
    kind, data = case
    try:
        msg = m.decode(kind, data)
    except m.MessageError as exc:
        assert str(exc).startswith(kind.__name__)
        return
    assert type(msg) is kind
    assert round_trip(msg) == msg  # a valid message: it passes every check again
