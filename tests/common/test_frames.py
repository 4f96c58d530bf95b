"""Conventions of graspstate.common.frames checked against pinocchio and finite differences."""

import numpy as np
import pinocchio as pin
import pytest

from graspstate.common import frames as fr


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return fr.so3_exp(rng.normal(size=3) * 1.5)


@pytest.mark.parametrize("trial", range(20))
def test_so3_exp_log_match_pinocchio(trial: int) -> None:
    rng = np.random.default_rng((7, trial))  # one stream per trial: independent of test order
    w = rng.normal(size=3) * rng.uniform(0.0, 3.0)
    np.testing.assert_allclose(fr.so3_exp(w), pin.exp3(w), atol=1e-12)
    R = pin.exp3(w)
    np.testing.assert_allclose(fr.so3_exp(fr.so3_log(R)), R, atol=1e-9)
    np.testing.assert_allclose(fr.so3_log(R), pin.log3(R), atol=1e-7)


def test_so3_log_near_pi() -> None:
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for th in (np.pi - 1e-6, np.pi - 1e-3, np.pi):
        R = fr.so3_exp(axis * th)
        np.testing.assert_allclose(fr.so3_exp(fr.so3_log(R)), R, atol=1e-8)


def test_pose_inverse_and_transform_match_pinocchio() -> None:
    rng = np.random.default_rng(8)
    for _ in range(10):
        R, p = random_rotation(rng), rng.normal(size=3)
        X = fr.pose(R, p)
        M = pin.SE3(R, p)
        np.testing.assert_allclose(fr.inverse(X), M.inverse().homogeneous, atol=1e-12)
        pts = rng.normal(size=(5, 3))
        np.testing.assert_allclose(fr.transform_points(X, pts),
                                   np.array([M.act(v) for v in pts]), atol=1e-12)


def test_quaternion_order_is_wxyz_and_matches_pinocchio() -> None:
    rng = np.random.default_rng(9)
    for _ in range(20):
        R = random_rotation(rng)
        q = fr.quat_wxyz_from_matrix(R)
        assert q[0] >= 0.0
        np.testing.assert_allclose(fr.matrix_from_quat_wxyz(q), R, atol=1e-12)
        qp = pin.Quaternion(R)  # pinocchio stores (x, y, z, w) in coeffs()
        c = qp.coeffs()
        ref = np.array([c[3], c[0], c[1], c[2]])
        np.testing.assert_allclose(q, ref * np.sign(ref[0]), atol=1e-9)
    # A 90 deg turn about z is (cos 45, 0, 0, sin 45) in (w, x, y, z).
    q = fr.quat_wxyz_from_matrix(fr.so3_exp([0, 0, np.pi / 2]))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_rpy_matches_pinocchio() -> None:
    rng = np.random.default_rng(10)
    for _ in range(20):
        rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        R = fr.matrix_from_rpy(rpy)
        np.testing.assert_allclose(R, pin.rpy.rpyToMatrix(*rpy), atol=1e-12)
        np.testing.assert_allclose(fr.rpy_from_matrix(R), rpy, atol=1e-9)


def test_euler_rate_matrix_against_finite_differences() -> None:
    rng = np.random.default_rng(11)
    for _ in range(10):
        rpy = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        omega = rng.normal(size=3)
        h = 1e-6
        # omega in P: R(t+h) = Exp(omega h) R(t)
        R1 = fr.so3_exp(omega * h) @ fr.matrix_from_rpy(rpy)
        R0 = fr.so3_exp(-omega * h) @ fr.matrix_from_rpy(rpy)
        rates_fd = (fr.rpy_from_matrix(R1) - fr.rpy_from_matrix(R0)) / (2 * h)
        np.testing.assert_allclose(fr.euler_rate_matrix(rpy) @ omega, rates_fd, atol=1e-6)
    with pytest.raises(ValueError, match="singular"):
        fr.euler_rate_matrix([0.0, np.pi / 2, 0.0])


def test_retract_and_local_delta_are_inverse() -> None:
    rng = np.random.default_rng(12)
    for _ in range(10):
        X = fr.pose(random_rotation(rng), rng.normal(size=3))
        d = rng.normal(size=6) * 0.3
        np.testing.assert_allclose(fr.local_delta(X, fr.retract(X, d)), d, atol=1e-9)
    # The rotation part of delta is expressed in P: a point on the object moves by dtheta x r.
    X = fr.pose(random_rotation(rng), rng.normal(size=3))
    r_O = rng.normal(size=3)
    d = np.r_[0, 0, 0, 1e-7 * rng.normal(size=3)]
    moved = (fr.transform_points(fr.retract(X, d), r_O[None])[0]
             - fr.transform_points(X, r_O[None])[0])
    r_P = X[:3, :3] @ r_O
    np.testing.assert_allclose(moved, np.cross(d[3:], r_P), atol=1e-12)


def test_pose_error() -> None:
    rng = np.random.default_rng(13)
    X = fr.pose(random_rotation(rng), [0.1, 0.2, 0.3])
    Y = fr.retract(X, [0.003, -0.004, 0.0, 0.0, 0.0, np.radians(2.0)])
    dp, dth = fr.pose_error(X, Y)
    assert dp == pytest.approx(0.005)
    assert np.degrees(dth) == pytest.approx(2.0)


def test_vectorised_pose_errors_and_deltas_equal_the_single_ones() -> None:
    rng = np.random.default_rng(7)
    Xs, Ys = [], []
    angles = [0.0, 1e-8, 1e-3, 0.5, 2.0, np.pi - 1e-5, np.pi]  # the small and near-pi branches
    for k in range(40):
        X = fr.retract(np.eye(4), rng.normal(size=6))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        th = angles[k] if k < len(angles) else rng.uniform(0, np.pi)
        Y = fr.retract(X, np.concatenate([rng.normal(scale=0.01, size=3), th * axis]))
        Xs.append(X)
        Ys.append(Y)
    X, Y = np.array(Xs), np.array(Ys)
    dp, dth = fr.pose_errors(X, Y)
    single = np.array([fr.pose_error(a, b) for a, b in zip(X, Y, strict=True)])
    np.testing.assert_allclose(dp, single[:, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(dth, single[:, 1], rtol=0, atol=1e-12)
    d = fr.local_deltas(X, Y)
    d1 = np.array([fr.local_delta(a, b) for a, b in zip(X, Y, strict=True)])
    np.testing.assert_allclose(d, d1, rtol=0, atol=1e-9)
