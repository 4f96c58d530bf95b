"""Frames, poses, rotations and units: the conventions of graspstate, in one place.

Frames
------
- ``P``  palm: the root link of the hand URDF. Every estimate, contact and message pose is in P.
- ``O``  object: the frame the object's mesh, convex pieces and tags are defined in.
- ``C``  camera: OpenCV convention, z forward along the optical axis, x right, y down.
- ``F``  a hand link (one frame per URDF link).
- ``W``  world (simulator only; the estimator never sees it).
- ``T``  an AprilTag: origin at the tag centre, x right and y down as the printed tag is seen
  from the front, z into the object (libapriltag's convention).

Names
-----
``X_AB`` is the pose of frame B in frame A as a 4x4 homogeneous matrix, so ``p_A = X_AB @ p_B``.
``p_AB_A`` is the position of B's origin from A's, expressed in A; ``R_AB`` the rotation part.
``p_P`` is a point expressed in P.

Units
-----
SI inside: metres, radians, seconds, newtons, newton-metres. Time is an integer ``stamp_ns``
(nanoseconds of the robot's clock). Millimetres and degrees appear only in reports.

Rotations
---------
- Quaternions are ordered ``(w, x, y, z)`` everywhere (messages, files). scipy uses
  ``(x, y, z, w)``: convert with :func:`quat_wxyz_from_matrix` / :func:`matrix_from_quat_wxyz`.
- Euler angles (the paper's pose parameterisation, used only for reports and for the paper's ``W``
  matrix) are ``rpy = (roll, pitch, yaw)`` with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
- The EKF does not store Euler angles. Its pose error is ``delta = (dp, dtheta)`` with
  ``p = p_ref + dp`` and ``R = Exp(dtheta) @ R_ref``: a rotation vector applied on the left, i.e.
  expressed in P. With this choice the paper's ``W`` (Eq. 7) becomes the identity: an object twist
  ``(v, omega)`` in P (v of the object origin) integrates directly into ``delta``. No singularity at
  +-90 deg pitch. :func:`euler_rate_matrix` gives the paper's ``W`` for comparison.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

_EPS = 1e-12


def skew(v: ArrayLike) -> F64:
    """The 3x3 matrix ``[v]x`` with ``[v]x @ u == cross(v, u)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _so3_exp_rows(x: float, y: float, z: float) -> tuple[tuple[float, float, float], ...]:
    """Rodrigues' formula on Python floats: the rows of ``Exp((x, y, z))``."""
    # Scalar math: this runs at every predicted joint state and several times per fusion
    # step, and numpy's per-call overhead on 3-vectors dominates its cost.
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5  # sin(th)/th and (1 - cos(th))/th^2 to second order
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return ((1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y),
            (b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x),
            (b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)))


def so3_exp(w: ArrayLike) -> F64:
    """Rotation matrix of the rotation vector ``w`` (rad), Rodrigues' formula."""
    x, y, z = np.asarray(w, dtype=float).tolist()
    return np.array(_so3_exp_rows(x, y, z))


def so3_log(R: ArrayLike) -> F64:
    """Rotation vector (rad) of the rotation matrix ``R``; the inverse of :func:`so3_exp`."""
    R = np.asarray(R, dtype=float)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = min(1.0, max(-1.0, (r00 + r11 + r22 - 1.0) * 0.5))
    th = math.acos(c)
    v = (r21 - r12, r02 - r20, r10 - r01)
    if th < 1e-6:
        return np.array([0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
    if np.pi - th < 1e-4:
        # Near pi the antisymmetric part vanishes: (R + R^T)/2 = cos(th) I + (1 - cos(th)) a a^T.
        A = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)
        k = int(np.argmax(np.diag(A)))
        axis = A[:, k] / np.sqrt(max(A[k, k], _EPS))
        if axis @ np.array(v) < 0.0:
            axis = -axis
        return th * axis / np.linalg.norm(axis)
    f = th / (2.0 * math.sin(th))
    return np.array([f * v[0], f * v[1], f * v[2]])


def so3_log_many(R: ArrayLike) -> F64:
    """:func:`so3_log` of a stack of rotations (k, 3, 3) -> (k, 3), vectorised; the few within
    1e-4 rad of pi go through :func:`so3_log` one by one."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    c = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) * 0.5, -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    small = th < 1e-6
    f = np.where(small, 0.5, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    out = f[:, None] * v
    for i in np.flatnonzero(np.pi - th < 1e-4):
        out[i] = so3_log(R[i])
    return out


def pose_errors(X_true: ArrayLike, X_est: ArrayLike) -> tuple[F64, F64]:
    """:func:`pose_error` of pose pairs (k, 4, 4), vectorised: position errors (k,) m and
    rotation error angles (k,) rad."""
    X_true = np.asarray(X_true, dtype=float)
    X_est = np.asarray(X_est, dtype=float)
    dp = np.linalg.norm(X_true[:, :3, 3] - X_est[:, :3, 3], axis=1)
    # trace(R_t^T R_e) is the sum of the elementwise product
    tr = np.einsum("kij,kij->k", X_true[:, :3, :3], X_est[:, :3, :3])
    return dp, np.arccos(np.clip((tr - 1.0) * 0.5, -1.0, 1.0))


def local_deltas(X_ref: ArrayLike, X: ArrayLike) -> F64:
    """:func:`local_delta` of pose pairs (k, 4, 4) -> (k, 6), vectorised."""
    X_ref = np.asarray(X_ref, dtype=float)
    X = np.asarray(X, dtype=float)
    out = np.empty((len(X), 6))
    out[:, :3] = X[:, :3, 3] - X_ref[:, :3, 3]
    out[:, 3:] = so3_log_many(X[:, :3, :3] @ np.swapaxes(X_ref[:, :3, :3], 1, 2))
    return out


def pose(R: ArrayLike, p: ArrayLike) -> F64:
    """4x4 homogeneous matrix from a rotation ``R`` (3x3) and a translation ``p`` (3, m)."""
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def inverse(X_AB: ArrayLike) -> F64:
    """``X_BA`` from ``X_AB``."""
    X_AB = np.asarray(X_AB, dtype=float)
    R = X_AB[:3, :3]
    return pose(R.T, -R.T @ X_AB[:3, 3])


def transform_points(X_AB: ArrayLike, p_B: ArrayLike) -> F64:
    """Points ``p_B`` (N, 3) expressed in A: ``(N, 3)``."""
    X_AB = np.asarray(X_AB, dtype=float)
    p_B = np.asarray(p_B, dtype=float)
    return p_B @ X_AB[:3, :3].T + X_AB[:3, 3]


def quat_wxyz_from_matrix(R: ArrayLike) -> F64:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of the rotation matrix ``R``."""
    # Scalar math: this runs for every published estimate, and numpy's per-call cost on nine
    # numbers is several times the arithmetic.
    M = np.asarray(R, dtype=float).tolist()
    t = M[0][0] + M[1][1] + M[2][2]
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (M[2][1] - M[1][2]) / s, (M[0][2] - M[2][0]) / s, (M[1][0] - M[0][1]) / s]
    else:
        d = (M[0][0], M[1][1], M[2][2])
        i = d.index(max(d))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + M[i][i] - M[j][j] - M[k][k], _EPS))
        q = [0.0] * 4
        q[0] = (M[k][j] - M[j][k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (M[j][i] + M[i][j]) / s
        q[1 + k] = (M[k][i] + M[i][k]) / s
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = 1.0 / norm if q[0] >= 0.0 else -1.0 / norm
    return np.array([v * sign for v in q])


def matrix_from_quat_wxyz(q: ArrayLike) -> F64:
    """Rotation matrix of the quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_from_rpy(rpy: ArrayLike) -> F64:
    """``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` for ``rpy = (roll, pitch, yaw)`` in rad."""
    r, p, y = np.asarray(rpy, dtype=float)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def rpy_from_matrix(R: ArrayLike) -> F64:
    """``(roll, pitch, yaw)`` (rad) of ``R``; the inverse of :func:`matrix_from_rpy`."""
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return np.array([roll, pitch, yaw])


def euler_rate_matrix(rpy: ArrayLike) -> F64:
    """The paper's ``W`` (Eq. 7): ``rpy_dot = W @ omega_P`` for the angular velocity in P.

    Singular at pitch = +-90 deg (raises ``ValueError`` there), which is why the EKF works on an
    SO(3) error state instead.
    """
    _, p, y = np.asarray(rpy, dtype=float)
    # omega_P = E @ rpy_dot with the columns: roll axis Rz Ry x, pitch axis Rz y, yaw axis z.
    E = np.array([
        [np.cos(y) * np.cos(p), -np.sin(y), 0.0],
        [np.sin(y) * np.cos(p), np.cos(y), 0.0],
        [-np.sin(p), 0.0, 1.0],
    ])
    if abs(np.cos(p)) < 1e-9:
        raise ValueError("euler_rate_matrix: pitch is +-90 deg, the Euler rates are singular")
    return np.linalg.inv(E)


def pose_error(X_true: ArrayLike, X_est: ArrayLike) -> tuple[float, float]:
    """Position error (m) and rotation error angle (rad) between two poses in the same frame."""
    X_true = np.asarray(X_true, dtype=float)
    X_est = np.asarray(X_est, dtype=float)
    dp = float(np.linalg.norm(X_true[:3, 3] - X_est[:3, 3]))
    dR = X_true[:3, :3].T @ X_est[:3, :3]
    dth = float(np.arccos(np.clip((np.trace(dR) - 1.0) * 0.5, -1.0, 1.0)))
    return dp, dth


def retract(X: ArrayLike, delta: ArrayLike) -> F64:
    """Apply the EKF's pose error ``delta = (dp, dtheta)`` (6,) to ``X``: see the module text."""
    # Scalar math, as in so3_exp (half the time of the numpy version, the same to 1e-16).
    (r00, r01, r02, px), (r10, r11, r12, py), (r20, r21, r22, pz) = (
        np.asarray(X, dtype=float)[:3].tolist())
    dx, dy, dz, x, y, z = np.asarray(delta, dtype=float).tolist()
    (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = _so3_exp_rows(x, y, z)
    return np.array([
        [e00 * r00 + e01 * r10 + e02 * r20, e00 * r01 + e01 * r11 + e02 * r21,
         e00 * r02 + e01 * r12 + e02 * r22, px + dx],
        [e10 * r00 + e11 * r10 + e12 * r20, e10 * r01 + e11 * r11 + e12 * r21,
         e10 * r02 + e11 * r12 + e12 * r22, py + dy],
        [e20 * r00 + e21 * r10 + e22 * r20, e20 * r01 + e21 * r11 + e22 * r21,
         e20 * r02 + e21 * r12 + e22 * r22, pz + dz],
        [0.0, 0.0, 0.0, 1.0]])


def local_delta(X_ref: ArrayLike, X: ArrayLike) -> F64:
    """The ``delta`` with ``retract(X_ref, delta) == X``."""
    X_ref = np.asarray(X_ref, dtype=float)
    X = np.asarray(X, dtype=float)
    out = np.empty(6)
    out[:3] = X[:3, 3] - X_ref[:3, 3]
    out[3:] = so3_log(X[:3, :3] @ X_ref[:3, :3].T)
    return out
