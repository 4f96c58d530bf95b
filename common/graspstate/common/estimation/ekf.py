"""The grasp-state EKF of Pfanne et al. (RA-L 2018), Section III-A/B: pure functional math.

State and error state
---------------------
``y = (X_PO, b)``: the object pose in the palm frame P (4x4) and one bias per joint (rad, m).
The filter's error state is ``delta = (dp, dtheta, db)`` (6 + m): ``p = p_ref + dp``,
``R = Exp(dtheta) @ R_ref`` (a rotation vector on the left, expressed in P; see
:func:`graspstate.common.frames.retract`), ``b = b_ref + db``. Why not the paper's Euler angles:
no singularity at +-90 deg pitch, and the paper's ``W`` (Eq. 7, 17) becomes the identity, because
an object twist ``(v, omega)`` in P (``v`` of the object origin) integrates directly into ``delta``.

Joint bias sign
---------------
The encoders read ``q_meas = q_true + b + noise`` (as the simulator makes them), so the corrected
joints are ``q = q_meas - b`` and ``d c_f / d b = -J``. The paper's ``+J`` in Eq. 18/19 is the same
model with the opposite sign of the bias.

Steps
-----
- :func:`predict` (Eq. 4-8): object twist ``xi = G^+ J q_dot`` with ``A = G^T`` from
  :func:`~graspstate.common.estimation.contacts.grasp_matrix_rows` (contacts move with the
  fingers, least squares), applied by ``retract`` over ``dt``. ``F = I``: the exact first-order
  ``F`` differs from I by terms of order ``|xi| dt`` (the rotation of ``dtheta`` by ``omega dt`` and
  the change of ``G^+ J`` with the state), about 1e-3 per step here and swamped by ``Q``.
  ``P = P + Q dt`` (+ noise proportional to the predicted motion). The damped pseudo-inverse
  ignores twist directions the contacts barely constrain, and a contact motion no rigid motion
  explains (squeezing) moves nothing.
- :func:`update` (Eq. 9-19): perfect measurements ``z = 0 = h(y)`` per contact used,
  ``h = c_f - c_o`` (``FULL``, 3 rows, ``H = -(A, J)`` with ``A`` rows ``[I, -[c_o - p]x]`` =
  d c_o / d delta) or its normal component ``h = n^T (c_f - c_o) = d`` (``NORMAL``, 1 row,
  ``H = -n^T (A, J)``), see :class:`~graspstate.common.estimation.config.MeasurementModel`; the
  ``FULL`` rows are expressed in the contact frame (normal, tangents) so that the tangential
  rows carry their own noise. Numbered steps in the code: (1) innovation, (2) gate, (3) gain,
  (4) correct, (5) Joseph form and eigenvalue floor. The update is iterable (IEKF): pass the
  contacts re-run at an iterate and the original prior.

:class:`EkfState` snapshots are immutable (read-only arrays), so a history of them can be rolled
back to without copies.
"""


from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig, MeasurementModel
from graspstate.common.estimation.contacts import grasp_matrix_rows

F64 = NDArray[np.float64]


class ContactsLike(Protocol):
    """What the EKF reads from a set of n contact candidates (all in P, SI units)."""

    # Read-only members (properties), so frozen dataclasses and slices of them conform.
    @property
    def c_o_P(self) -> F64: ...  # (n, 3) nearest point on the object
    @property
    def c_f_P(self) -> F64: ...  # (n, 3) nearest point on the link
    @property
    def normal_P(self) -> F64: ...  # (n, 3) unit normal, object -> link
    @property
    def distance_m(self) -> F64: ...  # (n,) signed distance, < 0 penetration
    @property
    def J(self) -> F64: ...  # (n, 3, m) d c_f / d q, in P


def _add_diag(M: F64, values: F64 | float) -> None:
    """``M[i, i] += values[i]`` in place (a strided view of the diagonal: no index arrays)."""
    M.reshape(-1)[:: M.shape[0] + 1] += values


def _cross(a: F64, b: F64) -> F64:
    """Row-wise cross product of (n, 3) arrays (np.cross costs ~10x more on small inputs)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _spd_solve(S: F64, B: F64) -> F64:
    """``S^-1 B`` for a symmetric positive definite ``S`` (Cholesky, LAPACK ``dposv``).

    LAPACK directly: ``np.linalg.solve`` costs ~3x more on these small matrices. A matrix that is
    not numerically positive definite falls back to a general solve.
    """
    _, x, info = lapack.dposv(S, B)
    if info != 0:
        return np.asarray(np.linalg.solve(S, B), dtype=np.float64)
    return x


def _frozen(a: ArrayLike, shape: tuple[int, ...], name: str) -> F64:
    out = np.array(a, dtype=float)  # always a private copy
    if out.shape != shape:
        raise ValueError(f"EkfState.{name} has shape {out.shape}, expected {shape}")
    out.setflags(write=False)
    return out


_NO_CAMERAS = np.zeros(0)
_NO_CAMERAS.setflags(write=False)


@dataclass(frozen=True, slots=True)
class EkfState:
    """One snapshot of the filter: sensor time, object pose in P, joint biases, camera
    extrinsic corrections and covariance.

    ``X_PO`` (4, 4); ``bias_rad`` (m,) with ``q = q_meas - bias``; ``camera_ids`` (k,) the cameras
    whose extrinsics are estimated and ``camera_err`` (6k,) their corrections ``(p, theta)`` (m,
    rad; :mod:`graspstate.common.estimation.camera_states`), none by default; ``P`` (6+m+6k,
    6+m+6k) the covariance of ``delta = (dp [m], dtheta [rad], db [rad], dc [m, rad])``. Arrays
    are private read-only copies.
    """

    stamp_ns: int
    X_PO: F64
    bias_rad: F64
    P: F64
    camera_ids: tuple[str, ...] = ()
    camera_err: F64 = field(default_factory=lambda: _NO_CAMERAS)

    def __post_init__(self) -> None:
        bias = np.asarray(self.bias_rad, dtype=float).ravel()
        m = bias.shape[0]
        n = 6 + m + 6 * len(self.camera_ids)
        object.__setattr__(self, "X_PO", _frozen(self.X_PO, (4, 4), "X_PO"))
        object.__setattr__(self, "bias_rad", _frozen(bias, (m,), "bias_rad"))
        object.__setattr__(self, "P", _frozen(self.P, (n, n), "P"))
        object.__setattr__(self, "camera_ids", tuple(self.camera_ids))
        object.__setattr__(self, "camera_err", _frozen(
            np.asarray(self.camera_err, dtype=float).ravel(), (6 * len(self.camera_ids),),
            "camera_err"))

    @classmethod
    def _trusted(cls, stamp_ns: int, X_PO: F64, bias_rad: F64, P: F64,
                 camera_ids: tuple[str, ...] = (), camera_err: F64 = _NO_CAMERAS) -> EkfState:
        """Without checks or copies, for arrays this module made and owns (the predict hot
        path): they are made read-only here, so the caller must not keep writing to them."""
        out = object.__new__(cls)
        for a in (X_PO, bias_rad, P, camera_err):
            a.setflags(write=False)
        object.__setattr__(out, "stamp_ns", stamp_ns)
        object.__setattr__(out, "X_PO", X_PO)
        object.__setattr__(out, "bias_rad", bias_rad)
        object.__setattr__(out, "P", P)
        object.__setattr__(out, "camera_ids", camera_ids)
        object.__setattr__(out, "camera_err", camera_err)
        return out

    @property
    def m(self) -> int:
        """Number of joints."""
        return self.bias_rad.shape[0]

    def camera_block(self, camera_id: str) -> int | None:
        """Index in ``delta`` of the first of the 6 states of ``camera_id`` (None: not
        estimated)."""
        if camera_id not in self.camera_ids:
            return None
        return 6 + self.m + 6 * self.camera_ids.index(camera_id)

    def at_stamp(self, stamp_ns: int) -> EkfState:
        """This state, unchanged, at ``stamp_ns`` (its read-only arrays shared)."""
        return EkfState._trusted(stamp_ns, self.X_PO, self.bias_rad, self.P, self.camera_ids,
                                 self.camera_err)

    def with_covariance_of(self, other: EkfState) -> EkfState:
        """This state's mean with ``other``'s stamp and covariance (an IEKF linearisation point:
        the iterate's mean, the prior's covariance). Same layout required."""
        if other.camera_ids != self.camera_ids:
            raise ValueError(f"EkfState: cameras {self.camera_ids} and {other.camera_ids} differ")
        return EkfState._trusted(other.stamp_ns, self.X_PO, self.bias_rad, other.P,
                                 self.camera_ids, self.camera_err)

    @property
    def pose_covariance(self) -> F64:
        """(6, 6) covariance of ``(dp, dtheta)`` (m^2, rad^2)."""
        return self.P[:6, :6]

    @property
    def bias_std_rad(self) -> F64:
        """(m,) standard deviations of the joint biases (rad)."""
        return np.sqrt(np.diag(self.P)[6:6 + self.m])


def initial_state(stamp_ns: int, X_PO: ArrayLike, m: int, sigma_pos_m: float,
                  sigma_rot_rad: float, sigma_bias_rad: float,
                  bias_rad: ArrayLike | None = None) -> EkfState:
    """Initial snapshot ``y_0, P_0``: diagonal covariance, biases zero unless given."""
    var = np.concatenate([np.full(3, sigma_pos_m**2), np.full(3, sigma_rot_rad**2),
                          np.full(m, sigma_bias_rad**2)])
    bias = np.zeros(m) if bias_rad is None else np.asarray(bias_rad, dtype=float)
    return EkfState(int(stamp_ns), np.asarray(X_PO, dtype=float), bias, np.diag(var))


def process_noise_diag(m: int, config: EkfConfig) -> F64:
    """Diagonal of ``Q`` per second (6+m,): pose and bias random walks (a fresh array)."""
    return _noise_diag(m, config.sigma_pos_rw_m, config.sigma_rot_rw_rad,
                       config.sigma_bias_rw_rad).copy()


@functools.lru_cache(maxsize=32)
def _noise_diag(m: int, pos: float, rot: float, bias: float) -> F64:
    out = np.concatenate([np.full(3, pos**2), np.full(3, rot**2), np.full(m, bias**2)])
    out.setflags(write=False)
    return out


class TwistFit(NamedTuple):
    """The least-squares object twist and how well a rigid motion explains the contacts."""

    xi: F64  # (6,) (v of the object origin, omega), in P
    rel_residual: float  # |A xi - u| / |u| (0: rigid, ~1: no rigid motion fits; 0 if u = 0)


def fit_object_twist(cands: ContactsLike, p_PO: F64, q_dot_rad_s: F64,
                     damping: float) -> TwistFit:
    """Least-squares object twist ``xi = (v, omega)`` (6,) in P from the finger velocities (Eq. 7).

    ``v`` is the velocity of the object origin ``p_PO``. Solves ``A xi = J q_dot`` with the damped
    normal equations ``(A^T A + damping I) xi = A^T J q_dot``: the Moore-Penrose solution in every
    direction whose singular value is well above ``sqrt(damping)`` (m), zero in the others (one
    contact leaves 3 directions free, two contacts leave the rotation about their line).
    """
    A = grasp_matrix_rows(cands.c_o_P, p_PO)  # (3n, 6), A = G^T
    u = np.einsum("nij,j->ni", cands.J, q_dot_rad_s).reshape(-1)  # contact velocities (3n,)
    AtA = A.T @ A
    _add_diag(AtA, damping)
    xi = _spd_solve(AtA, A.T @ u)
    norm_u = float(np.sqrt(u @ u))
    res = A @ xi - u
    return TwistFit(xi, float(np.sqrt(res @ res)) / norm_u if norm_u > 0.0 else 0.0)


def object_twist(cands: ContactsLike, p_PO: F64, q_dot_rad_s: F64, damping: float) -> F64:
    """The twist of :func:`fit_object_twist` alone (6,)."""
    return fit_object_twist(cands, p_PO, q_dot_rad_s, damping).xi


@dataclass(frozen=True, slots=True)
class TwistMap:
    """:func:`fit_object_twist` for fixed contacts as three matrices, so that the joint states
    between two fusion steps (which all move the object with the same contacts) cost three
    small products each instead of a least-squares solve.

    ``twist`` (6, m): ``q_dot -> xi_ref``, the twist with ``v`` of the point ``p_ref_m`` (3,) (P);
    ``residual`` (3n, m): ``q_dot -> A xi - u``; ``velocity`` (3n, m): ``q_dot -> u``. For an
    object origin at ``p`` the twist is ``v = v_ref + omega x (p - p_ref)``: the same fit, with the
    damping applied to the velocity of ``p_ref`` (equal to :func:`fit_object_twist` at
    ``p = p_ref``; the difference elsewhere is of the order of the damping times the shift).
    """

    twist: F64
    residual: F64
    velocity: F64
    p_ref_m: F64
    stacked: F64  # (6 + 6n, m): twist, velocity, residual, for one product per joint state

    @classmethod
    def of(cls, cands: ContactsLike, p_ref_m: F64, damping: float) -> TwistMap:
        """The map of ``cands`` about ``p_ref_m`` with the pseudo-inverse's ``damping`` (m^2)."""
        A = grasp_matrix_rows(cands.c_o_P, p_ref_m)  # (3n, 6)
        Jr = np.asarray(cands.J, dtype=float).reshape(A.shape[0], -1)  # (3n, m)
        AtA = A.T @ A
        _add_diag(AtA, damping)
        twist = _spd_solve(AtA, A.T @ Jr)  # (6, m)
        residual = A @ twist - Jr
        return cls(twist, residual, Jr, np.array(p_ref_m, dtype=float),
                   np.ascontiguousarray(np.vstack([twist, Jr, residual])))

    def fit(self, p_PO: F64, q_dot_rad_s: F64) -> TwistFit:
        """The twist (``v`` of ``p_PO``) and relative residual for joint velocities ``q_dot``."""
        y = self.stacked @ q_dot_rad_s
        k = 6 + self.velocity.shape[0]
        u, res = y[6:k], y[k:]
        uu = float(u @ u)
        # scalars: np.cross and numpy scalar arithmetic cost several times more on 3-vectors
        vx, vy, vz, wx, wy, wz = y[:6].tolist()
        p0, p1, p2 = np.asarray(p_PO, dtype=float).tolist()
        r0, r1, r2 = self.p_ref_m.tolist()
        d0, d1, d2 = p0 - r0, p1 - r1, p2 - r2
        xi = np.array([vx + wy * d2 - wz * d1, vy + wz * d0 - wx * d2, vz + wx * d1 - wy * d0,
                       wx, wy, wz])
        return TwistFit(xi, math.sqrt(float(res @ res) / uu) if uu > 0.0 else 0.0)


def predict(state: EkfState, q_dot_rad_s: ArrayLike, dt_s: float,
            cands: ContactsLike | TwistMap | None, config: EkfConfig) -> EkfState:
    """Prediction (Eq. 4-8): move the object with the contacts, grow ``P`` by ``Q dt``.

    ``q_dot_rad_s`` (m,) joint velocities (the bias is constant, so measured rates are true
    rates); ``dt_s`` > 0 the time to the new stamp; ``cands`` the contacts assumed fixed on both
    bodies, or their :class:`TwistMap` (None or empty: the pose is unchanged). When no rigid
    motion explains the contact velocities (relative residual above
    ``config.predict_max_residual``, e.g. fingers squeezing the object from opposite sides) the
    object is not moved: the least-squares twist of such a motion is an artefact of the contact
    layout (spurious rotations). The new stamp is ``stamp_ns + dt``.
    """
    if not dt_s > 0.0:
        raise ValueError(f"predict: dt_s is {dt_s}, expected > 0")
    q_dot = np.asarray(q_dot_rad_s, dtype=float)
    X = state.X_PO
    var = _noise_diag(state.m, config.sigma_pos_rw_m, config.sigma_rot_rw_rad,
                      config.sigma_bias_rw_rad) * dt_s
    fit = None
    if isinstance(cands, TwistMap):
        fit = cands.fit(X[:3, 3], q_dot)
    elif cands is not None and len(cands.distance_m) > 0:
        fit = fit_object_twist(cands, X[:3, 3], q_dot, config.pinv_damping)
    if fit is not None and fit.rel_residual <= config.predict_max_residual:
        delta = fit.xi * dt_s
        X = fr.retract(X, delta)
        var[:6] += (config.motion_noise_frac * delta) ** 2
    P = state.P.copy()
    if state.camera_ids:  # the camera corrections are constants: no process noise
        var = np.concatenate([var, np.zeros(6 * len(state.camera_ids))])
    _add_diag(P, var)
    return EkfState._trusted(state.stamp_ns + round(dt_s * 1e9), X, state.bias_rad, P,
                             state.camera_ids, state.camera_err)


def predict_between(state: EkfState, q_from_rad: F64, stamp_from_ns: int, q_to_rad: F64,
                    stamp_to_ns: int, cands: ContactsLike | TwistMap | None,
                    config: EkfConfig) -> EkfState:
    """:func:`predict` from one joint state (measured joints, rad; stamp, ns) to the next: the
    joint velocities are their difference over the time between them."""
    dt = (stamp_to_ns - stamp_from_ns) * 1e-9
    return predict(state, (q_to_rad - q_from_rad) / dt, dt, cands, config)


class Measurement(NamedTuple):
    """Contact rows at one linearisation point: ``h`` (r,), ``H`` (r, 6+m), rows per contact."""

    h: F64
    H: F64
    rows_per_contact: int


def contact_frames(normals: F64) -> F64:
    """Per contact the rows ``(n, t1, t2)`` (k, 3, 3): the unit normal and two unit tangents.

    Branch-free orthonormal basis of Duff et al. (JCGT 2017), vectorised (no norms, no argmin).
    """
    nrm = np.asarray(normals, dtype=float)
    x, y, z = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    sign = np.copysign(1.0, z)
    a = -1.0 / (sign + z)
    b = x * y * a
    out = np.empty((len(nrm), 3, 3))
    out[:, 0] = nrm
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = 1.0 + sign * x * x * a, sign * b, -sign * x
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = b, sign + y * y * a, -y
    return out


def contact_measurement(cands: ContactsLike, p_PO: F64, model: MeasurementModel) -> Measurement:
    """``h(y)`` and ``H = dh/d delta`` of the contacts (Eq. 16-19, bias sign as in the module).

    ``NORMAL``: ``h_i = d_i``, ``H_i = -[n_i, (c_o,i - p) x n_i, n_i^T J_i]``, which is
    ``-n_i^T (A_i, J_i)`` written without forming ``A``. ``FULL``: ``h_i = c_f,i - c_o,i`` and
    ``H_i = -(A_i, J_i)``, both expressed in the contact frame :func:`contact_frames` (rows
    normal, tangent, tangent) so that the tangential rows can carry their own noise.
    """
    n = len(cands.distance_m)
    J = cands.J
    m = J.shape[2]
    if model is MeasurementModel.NORMAL:
        nrm = cands.normal_P
        H = np.empty((n, 6 + m))
        H[:, :3] = -nrm
        H[:, 3:6] = _cross(nrm, cands.c_o_P - p_PO)  # -(r x n) = n x r
        H[:, 6:] = -np.einsum("ni,nij->nj", nrm, J)
        return Measurement(np.asarray(cands.distance_m, dtype=float), H, 1)
    T = contact_frames(cands.normal_P)  # (n, 3, 3)
    H_P = np.empty((n, 3, 6 + m))
    np.negative(grasp_matrix_rows(cands.c_o_P, p_PO).reshape(n, 3, 6), out=H_P[:, :, :6])
    np.negative(J, out=H_P[:, :, 6:])
    H = np.einsum("nij,njk->nik", T, H_P).reshape(3 * n, 6 + m)
    h = np.einsum("nij,nj->ni", T, cands.c_f_P - cands.c_o_P).reshape(-1)
    return Measurement(h, H, 3)


class UpdateResult(NamedTuple):
    """The corrected snapshot and what the update did."""

    state: EkfState
    used: NDArray[np.bool_]  # (n,) contacts that passed the gate
    nis: F64  # (n,) normalised innovation squared per contact (before gating)
    nis_fused: float = 0.0  # r^T S^-1 r over the fused rows (chi-square(rows) if consistent)
    rows_fused: int = 0


def _floor_eigenvalues(P: F64, floor: float) -> F64:
    """Symmetric ``P`` with every eigenvalue at least ``floor`` (a no-op when already so)."""
    P = 0.5 * (P + P.T)
    shifted = P.copy()
    _add_diag(shifted, -floor)
    # Cholesky of P - floor I succeeds iff min eig > floor: the cheap common case.
    # shifted is scratch and symmetric: its transpose is the Fortran-order array LAPACK takes
    # without a copy
    if lapack.dpotrf(shifted.T, overwrite_a=True)[1] == 0:
        return P
    w, V = np.linalg.eigh(P)
    P = (V * np.maximum(w, floor)) @ V.T
    return 0.5 * (P + P.T)


def state_delta(a: EkfState, b: EkfState) -> F64:
    """``b ⊖ a``: the error state taking ``a`` to ``b`` (6+m+6k,; the same cameras in both)."""
    if a.camera_ids != b.camera_ids:
        raise ValueError(f"state_delta: cameras {a.camera_ids} and {b.camera_ids} differ")
    return np.concatenate([fr.local_delta(a.X_PO, b.X_PO), b.bias_rad - a.bias_rad,
                           b.camera_err - a.camera_err])


def apply_delta(state: EkfState, delta: ArrayLike, P: ArrayLike) -> EkfState:
    """``state ⊕ delta`` with covariance ``P`` (same stamp)."""
    d = np.asarray(delta, dtype=float)
    m = state.m
    return EkfState(state.stamp_ns, fr.retract(state.X_PO, d[:6]), state.bias_rad + d[6:6 + m],
                    np.asarray(P, dtype=float), state.camera_ids, state.camera_err + d[6 + m:])


def with_camera(state: EkfState, camera_id: str, sigma_pos_m: float,
                sigma_rot_rad: float) -> EkfState:
    """``state`` with the 6 extrinsic states of ``camera_id`` appended: correction 0, variance
    ``sigma^2`` per axis, uncorrelated with the rest (the calibration's own error)."""
    if camera_id in state.camera_ids:
        raise ValueError(f"with_camera: camera {camera_id} is estimated already")
    n = state.P.shape[0]
    P = np.zeros((n + 6, n + 6))
    P[:n, :n] = state.P
    P[n:n + 3, n:n + 3] = np.eye(3) * sigma_pos_m**2
    P[n + 3:, n + 3:] = np.eye(3) * sigma_rot_rad**2
    return EkfState(state.stamp_ns, state.X_PO, state.bias_rad, P,
                    (*state.camera_ids, camera_id), np.concatenate([state.camera_err,
                                                                    np.zeros(6)]))


def update_with_info(prior: EkfState, cands: ContactsLike, config: EkfConfig, *,
                     at: EkfState | None = None, sigma_m: ArrayLike | None = None,
                     gate_nis: ArrayLike | None = None,
                     noise_scale: float = 1.0) -> UpdateResult:
    """Contact update (Eq. 9-19) of ``prior``; ``cands`` were computed at the iterate ``at``.

    ``at`` None: a plain EKF update (``cands`` computed at ``prior``). Otherwise one IEKF iteration:
    ``delta = K (z - h(at) - H (prior ⊖ at))`` applied to ``prior``, with ``H`` and ``K`` at ``at``
    and the covariance from ``prior``. ``sigma_m`` (n,): the measurement standard deviation of
    each contact (m; default ``config.sigma_contact_m`` for all); ``gate_nis`` (n,): each
    contact's gate (default ``config.gate_nis``); ``noise_scale`` multiplies every standard
    deviation, the tangential ones too (see ``EkfConfig.contact_noise_period_s``). The stamp is
    the prior's.
    """
    n = len(cands.distance_m)
    if n == 0:
        return UpdateResult(prior, np.zeros(0, dtype=bool), np.zeros(0))
    lin = prior if at is None else at
    meas = contact_measurement(cands, lin.X_PO[:3, 3], config.measurement)
    H, k = meas.H, meas.rows_per_contact
    P = prior.P
    if H.shape[1] < P.shape[0]:  # camera states: contacts do not depend on them
        H = np.hstack([H, np.zeros((H.shape[0], P.shape[0] - H.shape[1]))])
    # (1) innovation z - h with z = 0, moved to the prior when linearised elsewhere (IEKF)
    r = -meas.h
    if at is not None:
        r = r - H @ state_delta(at, prior)
    sig = (np.full(n, config.sigma_contact_m) if sigma_m is None
           else np.asarray(sigma_m, dtype=float))
    if k == 1:
        r_var = (noise_scale * sig)**2  # (rows,)
    else:  # rows normal, tangent, tangent per contact
        r_var = np.empty((n, 3))
        r_var[:, 0] = noise_scale * sig
        r_var[:, 1:] = noise_scale * np.maximum(sig, config.sigma_tangent_m)[:, None]
        r_var = np.square(r_var, out=r_var).reshape(-1)
    PHt = P @ H.T
    S = H @ PHt
    _add_diag(S, r_var)
    # (2) gate: normalised innovation squared of each contact, its rows' r^2 / S_jj summed
    # (the correlations inside a contact's 3x3 block are ignored: a gate for absurd values only)
    nis = r * r / S.diagonal()
    if k > 1:
        nis = nis.reshape(n, k).sum(axis=1)
    used = nis <= (config.gate_nis if gate_nis is None else np.asarray(gate_nis, dtype=float))
    if not used.all():
        if not used.any():
            return UpdateResult(prior, used, nis)
        rows = np.repeat(used, k)
        H, r, PHt = H[rows], r[rows], PHt[:, rows]
        S = S[np.ix_(rows, rows)]
        r_var = r_var[rows]
    corrected = correct(prior, H, r, S, PHt, r_var, config.eig_floor)
    if corrected is None:  # a numerical failure never gets into the state: drop this update
        return UpdateResult(prior, np.zeros(n, dtype=bool), nis)
    return UpdateResult(corrected[0], used, nis, corrected[1], len(r))


def correct(prior: EkfState, H: F64, r: F64, S: F64, PHt: F64, r_var: F64,
            eig_floor: float) -> tuple[EkfState, float] | None:
    """Steps (3)-(5) of an update with rows ``H`` (k, 6+m), innovation ``r`` (k,), its
    covariance ``S = H P H^T + R`` (k, k), ``P H^T`` and the diagonal of ``R`` (k,), for any
    measurement (contacts, pixels): the corrected state and ``r^T S^-1 r``; None when the result
    is not finite."""
    # (3) gain K = P H^T S^-1 via a solve on the small symmetric S
    K = _spd_solve(S, PHt.T).T
    nis_fused = float(r @ _spd_solve(S, r[:, None])[:, 0])
    # (4) correct: prior ⊕ K r (relative to the prior, also when iterating)
    delta = K @ r
    # (5) Joseph form, symmetrised, eigenvalue floor
    IKH = -K @ H
    _add_diag(IKH, 1.0)
    P_new = IKH @ prior.P @ IKH.T + (K * r_var) @ K.T  # K R K^T, R diagonal
    if not (np.isfinite(delta).all() and np.isfinite(P_new).all()):
        return None
    P_new = _floor_eigenvalues(P_new, eig_floor)
    return apply_delta(prior, delta, P_new), nis_fused


def update(prior: EkfState, cands: ContactsLike, config: EkfConfig, *,
           at: EkfState | None = None, sigma_m: ArrayLike | None = None,
           gate_nis: ArrayLike | None = None) -> EkfState:
    """:func:`update_with_info` without the info: the corrected snapshot."""
    return update_with_info(prior, cands, config, at=at, sigma_m=sigma_m,
                            gate_nis=gate_nis).state
