"""Small coal helpers shared by the hand and object models and the kinematics service.

Conventions (coal 3, checked in ``tests/common/test_geometry.py``):

- :func:`signed_distance` returns the signed distance ``d`` (m) between two shapes placed at
  ``X_A1`` and ``X_A2`` in a common frame ``A``: ``d > 0`` is the gap when separated, ``d < 0`` the
  penetration depth (the shortest translation of shape 2 that separates the shapes has length
  ``-d``), computed by GJK, then EPA when the shapes overlap.
- The nearest points ``p1_A`` (on shape 1) and ``p2_A`` (on shape 2) are expressed in ``A``. When
  penetrating they are the witness points of the penetration: ``p1_A`` on the surface of shape 1
  inside shape 2 and vice versa, with ``p2_A - p1_A == d * n_A``.
- The normal ``n_A`` (unit, in ``A``) points from shape 1 towards shape 2 in both cases, so moving
  shape 2 along ``+n_A`` increases ``d``: ``p2_A - p1_A == d * n_A``.
"""

from __future__ import annotations

from typing import NamedTuple

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

# One request for every call: it is only read by coal.distance (no cached GJK guess is enabled),
# and building a request per call costs about 1 us of the ~4 us budget of a call.
_REQUEST = coal.DistanceRequest()
_REQUEST.enable_signed_distance = True


# Thinner than this fraction of its length a point set counts as flat (1 um over 10 cm).
_FLAT_RATIO = 1e-5


class DistanceAnswer(NamedTuple):
    """Signed distance (m), nearest points on shape 1 and 2 (3,) and the unit normal 1 -> 2 (3,)."""

    distance: float
    p1: F64
    p2: F64
    normal: F64


def convex_from_points(points: ArrayLike) -> coal.ConvexBase:
    """The convex hull (a ``coal.Convex``) of ``points`` (N, 3), N >= 4, not coplanar.

    Raises ValueError for fewer than 4, non-finite, coplanar or collinear points.

    The hull is expressed in the frame of the points. coal's ``convexHull`` takes a
    ``StdVec_Vec3s`` filled point by point, not a numpy array.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 4:
        raise ValueError(f"convex_from_points wants (N>=4, 3) points, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("convex_from_points: points contain NaN or inf")
    # coal's qhull call crashes the process (segfault) on flat or collinear sets: check first.
    centred = pts - pts.mean(axis=0)
    axes = np.linalg.svd(centred, full_matrices=False)[2]
    extent = np.ptp(centred @ axes.T, axis=0)
    if extent[2] <= _FLAT_RATIO * extent[0]:
        raise ValueError(f"convex_from_points: points are flat or collinear (extents {extent} m)")
    vec = coal.StdVec_Vec3s()
    for p in pts:
        vec.append(p)
    return coal.Convex.convexHull(vec, False, None)


def transform3s(X: ArrayLike) -> coal.Transform3s:
    """A ``coal.Transform3s`` from a 4x4 homogeneous matrix ``X`` (rotation, translation in m)."""
    X = np.asarray(X, dtype=float)
    if X.shape != (4, 4):
        raise ValueError(f"transform3s wants a 4x4 matrix, got shape {X.shape}")
    return coal.Transform3s(np.ascontiguousarray(X[:3, :3]), np.ascontiguousarray(X[:3, 3]))


def _as_transform(X: ArrayLike | coal.Transform3s) -> coal.Transform3s:
    return X if isinstance(X, coal.Transform3s) else transform3s(X)


def distance_answer(
    shape1: coal.CollisionGeometry,
    X_A1: ArrayLike | coal.Transform3s,
    shape2: coal.CollisionGeometry,
    X_A2: ArrayLike | coal.Transform3s,
) -> DistanceAnswer:
    """Signed distance, nearest points and normal of two shapes (see the module docstring).

    ``X_A1``, ``X_A2``: poses of the shapes' own frames in the common frame ``A`` (4x4 or
    ``coal.Transform3s``). Everything returned is expressed in ``A``.
    """
    res = coal.DistanceResult()
    d = coal.distance(shape1, _as_transform(X_A1), shape2, _as_transform(X_A2), _REQUEST, res)
    return DistanceAnswer(
        float(d),
        np.array(res.getNearestPoint1(), dtype=float),
        np.array(res.getNearestPoint2(), dtype=float),
        np.array(res.normal, dtype=float),
    )


def signed_distance(
    shape1: coal.CollisionGeometry,
    X_A1: ArrayLike | coal.Transform3s,
    shape2: coal.CollisionGeometry,
    X_A2: ArrayLike | coal.Transform3s,
) -> tuple[float, F64, F64]:
    """``(d, p1_A, p2_A)``: signed distance (m, negative = penetration) and nearest points.

    ``p1_A`` lies on shape 1 and ``p2_A`` on shape 2, both in the common frame ``A`` in which the
    poses ``X_A1``, ``X_A2`` (4x4 or ``coal.Transform3s``) are given. Use :func:`distance_answer`
    for the normal as well.
    """
    ans = distance_answer(shape1, X_A1, shape2, X_A2)
    return ans.distance, ans.p1, ans.p2
