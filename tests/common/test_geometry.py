"""coal signed distances and nearest points of graspstate.common.geometry against analytic answers.

Sign convention under test: ``d > 0`` is the gap between separated shapes, ``d < 0`` the
penetration depth (length of the shortest translation that separates them); the normal points
from shape 1 to shape 2 and ``p2 - p1 == d * n`` in both cases. Boxes are tested both as
``coal.Box`` and as the hull of their 8 corners built by ``convex_from_points``. Every case is also
run with both shapes moved by one common rigid transform: distances are unchanged and the points
move with it (they are expressed in the common frame).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import coal
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.geometry import (
    convex_from_points,
    distance_answer,
    signed_distance,
    transform3s,
)

TOL = 1e-6  # m, where the answer is exact
HALF = np.array([0.04, 0.025, 0.06])  # half extents of the reference box (m)


def box_shape(half: np.ndarray) -> coal.CollisionGeometry:
    return coal.Box(*(2.0 * half))


def hull_box(half: np.ndarray) -> coal.CollisionGeometry:
    return convex_from_points(np.array(list(itertools.product(*[(-h, h) for h in half]))))


BOXES: list[Callable[[np.ndarray], coal.CollisionGeometry]] = [box_shape, hull_box]
COMMON = [np.eye(4), fr.pose(fr.so3_exp([0.3, -0.7, 1.1]), [0.2, -0.1, 0.35])]


def translation(p: np.ndarray) -> np.ndarray:
    return fr.pose(np.eye(3), p)


def closest_on_box(c: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The point of the axis-aligned box nearest to an outside point ``c``."""
    return np.clip(c, -half, half)


def check(ans, d: float, p1: np.ndarray | None, p2: np.ndarray | None, X_AW: np.ndarray) -> None:
    assert ans.distance == pytest.approx(d, abs=TOL)
    if p1 is not None:
        np.testing.assert_allclose(ans.p1, fr.transform_points(X_AW, p1[None])[0], atol=TOL)
    if p2 is not None:
        np.testing.assert_allclose(ans.p2, fr.transform_points(X_AW, p2[None])[0], atol=TOL)
    np.testing.assert_allclose(ans.p2 - ans.p1, ans.distance * ans.normal, atol=TOL)
    assert np.linalg.norm(ans.normal) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("make_box", BOXES)
@pytest.mark.parametrize("X_AW", COMMON)
@pytest.mark.parametrize(
    "center",
    [np.array([0.0, 0.0, 0.09]),  # above the top face
     np.array([0.07, 0.05, 0.0]),  # beside a vertical edge
     np.array([-0.06, 0.04, -0.08])],  # off a corner
)
def test_sphere_box_separated(make_box, X_AW: np.ndarray, center: np.ndarray) -> None:
    r = 0.015
    q = closest_on_box(center, HALF)
    gap = float(np.linalg.norm(center - q))
    assert gap > r  # the case is separated
    p2 = center + r * (q - center) / gap
    ans = distance_answer(make_box(HALF), X_AW, coal.Sphere(r), X_AW @ translation(center))
    check(ans, gap - r, q, p2, X_AW)
    n_W = (center - q) / gap
    np.testing.assert_allclose(ans.normal, X_AW[:3, :3] @ n_W, atol=TOL)


@pytest.mark.parametrize("make_box", BOXES)
@pytest.mark.parametrize("X_AW", COMMON)
def test_sphere_box_penetrating(make_box, X_AW: np.ndarray) -> None:
    r = 0.015
    # Centre outside the box but closer than r to its +x face: depth r - gap along +x.
    c_out = np.array([HALF[0] + 0.005, 0.003, -0.01])
    ans = distance_answer(make_box(HALF), X_AW, coal.Sphere(r), X_AW @ translation(c_out))
    p2 = c_out - np.array([r, 0.0, 0.0])
    check(ans, -(r - 0.005), np.array([HALF[0], 0.003, -0.01]), p2, X_AW)
    # Centre inside, 4 mm under the -y face (the nearest face): depth r + 4 mm along -y.
    c_in = np.array([0.01, -HALF[1] + 0.004, 0.02])
    ans = distance_answer(make_box(HALF), X_AW, coal.Sphere(r), X_AW @ translation(c_in))
    check(ans, -(r + 0.004), np.array([0.01, -HALF[1], 0.02]), c_in + np.array([0.0, r, 0.0]), X_AW)
    np.testing.assert_allclose(ans.normal, X_AW[:3, :3] @ [0.0, -1.0, 0.0], atol=TOL)


@pytest.mark.parametrize("make1", BOXES)
@pytest.mark.parametrize("make2", BOXES)
@pytest.mark.parametrize("X_AW", COMMON)
def test_box_box_separated_corner_to_corner(make1, make2, X_AW: np.ndarray) -> None:
    half2 = np.array([0.01, 0.02, 0.015])
    gaps = np.array([0.003, 0.004, 0.012])
    c2 = HALF + half2 + gaps  # box 2 off box 1's (+,+,+) corner: the nearest points are corners
    ans = distance_answer(make1(HALF), X_AW, make2(half2), X_AW @ translation(c2))
    check(ans, float(np.linalg.norm(gaps)), HALF, c2 - half2, X_AW)


@pytest.mark.parametrize("make1", BOXES)
@pytest.mark.parametrize("make2", BOXES)
@pytest.mark.parametrize("X_AW", COMMON)
def test_box_box_penetrating(make1, make2, X_AW: np.ndarray) -> None:
    half2 = np.array([0.01, 0.02, 0.015])
    overlap = np.array([0.006, 0.009, 0.002])  # along x, y, z: the least one (z) is the depth
    c2 = HALF + half2 - overlap
    ans = distance_answer(make1(HALF), X_AW, make2(half2), X_AW @ translation(c2))
    check(ans, -0.002, None, None, X_AW)
    np.testing.assert_allclose(ans.normal, X_AW[:3, :3] @ [0.0, 0.0, 1.0], atol=TOL)
    # The witness points lie on the two z faces that overlap.
    p1_W = fr.transform_points(fr.inverse(X_AW), ans.p1[None])[0]
    p2_W = fr.transform_points(fr.inverse(X_AW), ans.p2[None])[0]
    assert p1_W[2] == pytest.approx(HALF[2], abs=TOL)
    assert p2_W[2] == pytest.approx(c2[2] - half2[2], abs=TOL)


def test_signed_distance_matches_distance_answer_and_accepts_transform3s() -> None:
    X = COMMON[1] @ translation(np.array([0.0, 0.0, 0.1]))
    d, p1, p2 = signed_distance(hull_box(HALF), COMMON[1], coal.Sphere(0.01), transform3s(X))
    ans = distance_answer(box_shape(HALF), transform3s(COMMON[1]), coal.Sphere(0.01), X)
    assert d == pytest.approx(0.1 - HALF[2] - 0.01, abs=TOL)
    assert d == pytest.approx(ans.distance, abs=TOL)
    np.testing.assert_allclose(p1, ans.p1, atol=TOL)
    np.testing.assert_allclose(p2, ans.p2, atol=TOL)


def test_transform3s_round_trip() -> None:
    X = COMMON[1]
    T = transform3s(X)
    np.testing.assert_allclose(T.getRotation(), X[:3, :3], atol=1e-15)
    np.testing.assert_allclose(T.getTranslation(), X[:3, 3], atol=1e-15)
    with pytest.raises(ValueError, match="4x4"):
        transform3s(np.eye(3))


def test_convex_from_points_hull_and_bad_input() -> None:
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(60, 3)) * 0.02
    hull = convex_from_points(pts)
    # A hull of random points keeps only its extreme points, and all lie within the input set.
    assert 4 <= hull.num_points < 60
    hull_pts = np.array(hull.points())
    assert np.min(np.linalg.norm(hull_pts[:, None] - pts[None], axis=2), axis=1).max() < 1e-12
    with pytest.raises(ValueError):
        convex_from_points(pts[:3])
    with pytest.raises(ValueError):
        convex_from_points(np.full((5, 3), np.nan))
    # Flat and collinear sets would crash coal's qhull: they are refused before.
    flat = np.column_stack([pts[:, :2], np.full(len(pts), 0.3)]) @ fr.so3_exp([0.4, 0.2, 0.1]).T
    with pytest.raises(ValueError, match="flat"):
        convex_from_points(flat)
    with pytest.raises(ValueError, match="flat"):
        convex_from_points(np.outer(np.linspace(0, 1, 6), [0.1, 0.2, -0.05]))
