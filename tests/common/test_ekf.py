"""The EKF math (graspstate.common.estimation.ekf) on real hands, objects, coal and pinocchio."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import ArrayLike

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig, MeasurementModel
from graspstate.common.estimation.contacts import ContactCandidates, contacts_from_gjk
from graspstate.common.grasp_synthesis import palm_grasp
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.common.models.objects import ObjectModel
from tests.common.grasp_scenes import (
    BOX_HALF_M,
    write_bias_fixture,
    write_box_object,
    write_parallel_gripper,
)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    d = tmp_path_factory.mktemp("scenes")
    return {"box": ObjectModel.load(write_box_object(d)),
            "gripper": HandModel.from_urdf(write_parallel_gripper(d)),
            "fixture": HandModel.from_urdf(write_bias_fixture(d))}


@pytest.fixture(scope="module")
def project_grasp() -> tuple[HandModel, ObjectModel, np.ndarray, np.ndarray]:
    hand = HandModel.from_urdf(DEFAULT_HAND_URDF)
    obj = ObjectModel.load("ketchup")
    fx = palm_grasp(hand, obj)
    assert (fx.cands.distance_m < 0.0).sum() >= 3, "the grasp synthesis found too few contacts"
    return hand, obj, fx.q_rad, fx.X_PO


def test_state_snapshots_are_immutable() -> None:
    X = fr.pose(fr.so3_exp([0.1, 0.2, 0.3]), [0.01, 0.02, 0.03])
    s = ekf.initial_state(5, X, 4, 0.02, 0.1, 0.05)
    X[0, 3] = 9.0  # the snapshot holds its own copy
    assert s.X_PO[0, 3] == pytest.approx(0.01)
    for a in (s.X_PO, s.bias_rad, s.P):
        with pytest.raises(ValueError):
            a[0] = 1.0
    assert s.P.shape == (10, 10) and s.bias_std_rad == pytest.approx([0.05] * 4)
    with pytest.raises(ValueError, match="P has shape"):
        ekf.EkfState(0, X, np.zeros(4), np.eye(9))


def _update_until_still(hand: HandModel, obj: ObjectModel, state: ekf.EkfState, q: np.ndarray,
                        cfg: EkfConfig, select: Callable[[ContactCandidates], ArrayLike],
                        n: int = 5) -> tuple[ekf.EkfState, ContactCandidates]:
    """Updates at a still hand, contacts re-run at each new state; ``select(cands) -> mask``."""
    ws = hand.new_workspace()
    for _ in range(n):
        cands = contacts_from_gjk(hand, ws, obj, state.X_PO, q - state.bias_rad)
        state = ekf.update(state, cands.select(select(cands)), cfg)
    return state, contacts_from_gjk(hand, ws, obj, state.X_PO, q - state.bias_rad)


@pytest.mark.parametrize("model", list(MeasurementModel))
def test_box_between_parallel_fingers_resolves_penetration(scenes, model) -> None:
    hand, box = scenes["gripper"], scenes["box"]
    q = np.array([BOX_HALF_M, BOX_HALF_M])  # both fingers touch the box at the origin
    offset = np.array([0.3, 0.9, 0.3]) / np.linalg.norm([0.3, 0.9, 0.3]) * 0.01  # 1 cm wrong
    s0 = ekf.initial_state(0, fr.pose(np.eye(3), offset), 2, 0.02, math.radians(5), 1e-4)
    ws = hand.new_workspace()
    before = contacts_from_gjk(hand, ws, box, s0.X_PO, q)
    assert before.distance_m.min() < -0.008  # the left finger is deep inside the estimate
    cfg = EkfConfig(measurement=model)
    s, after = _update_until_still(hand, box, s0, q, cfg, lambda c: c.distance_m < 0.0)
    assert after.distance_m.min() > -0.0005  # penetration gone (within the contact noise)
    err0, err = np.linalg.norm(offset), np.linalg.norm(s.X_PO[:3, 3])
    assert err < 0.7 * err0
    assert abs(s.X_PO[1, 3]) < 0.001  # the observable direction is right
    assert s.P[1, 1] < 0.01 * s0.P[1, 1]  # and now known


def _rigid_candidates(n: int, m: int, p_PO: np.ndarray,
                      rng: np.random.Generator) -> tuple[ContactCandidates, np.ndarray]:
    """Candidates whose Jacobians move every point as one rigid body: ``J_i = A_i M``."""
    c = p_PO + rng.normal(scale=0.03, size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    M = rng.normal(size=(6, m))
    from graspstate.common.estimation.contacts import grasp_matrix_rows

    A = grasp_matrix_rows(c, p_PO).reshape(n, 3, 6)
    J = np.einsum("nij,jk->nik", A, M)
    cands = ContactCandidates(np.arange(n), np.zeros(n, int), c, c, nrm, np.zeros(n), J)
    return cands, M


def test_predict_moves_object_with_rigidly_moving_contacts() -> None:
    rng = np.random.default_rng(11)
    X = fr.pose(fr.so3_exp([0.3, -0.2, 0.5]), [0.05, -0.01, 0.04])
    cands, M = _rigid_candidates(4, 7, X[:3, 3], rng)
    q_dot = rng.normal(size=7)
    xi_true = M @ q_dot  # (v of the origin, omega), in P
    exact = EkfConfig(pinv_damping=1e-12, motion_noise_frac=0.0)
    fit = ekf.fit_object_twist(cands, X[:3, 3], q_dot, exact.pinv_damping)
    np.testing.assert_allclose(fit.xi, xi_true, rtol=1e-6)
    assert fit.rel_residual < 1e-6  # a rigid motion explains the contacts
    xi = fit.xi
    s = ekf.initial_state(0, X, 7, 0.02, 0.1, 0.1)
    dt = 1e-3
    pred = ekf.predict(s, q_dot, dt, cands, exact)
    np.testing.assert_allclose(fr.local_delta(X, pred.X_PO), xi * dt, rtol=1e-9, atol=1e-15)
    assert pred.stamp_ns == 1_000_000
    q_diag = ekf.process_noise_diag(7, EkfConfig()) * dt
    np.testing.assert_allclose(np.diag(pred.P) - np.diag(s.P), q_diag, rtol=1e-9)
    # No contacts: the pose stays, only Q grows P.
    still = ekf.predict(s, q_dot, dt, ContactCandidates.empty(7), EkfConfig())
    np.testing.assert_array_equal(still.X_PO, X)
    # The default damping (1 cm) leaves such well-spread contacts almost untouched.
    np.testing.assert_allclose(ekf.object_twist(cands, X[:3, 3], q_dot, EkfConfig().pinv_damping),
                               xi_true, rtol=0.05, atol=0.05 * np.abs(xi_true).max())


def test_twist_map_is_the_least_squares_fit_about_its_reference_point() -> None:
    """The precomputed map of the predicted steps: at its reference point it is the fit itself
    (the default damping included); away from it, without damping, the fit for the new origin
    exactly (the twist moved along ``v = v_ref + omega x (p - p_ref)``); and the prediction
    through the map equals the prediction from the contacts. Squeezing keeps its residual."""
    rng = np.random.default_rng(12)
    X = fr.pose(fr.so3_exp([0.1, 0.4, -0.3]), [0.02, 0.03, 0.05])
    cands, _ = _rigid_candidates(4, 7, X[:3, 3], rng)
    q_dot = rng.normal(size=(5, 7))
    p_ref = X[:3, 3]
    damping = EkfConfig().pinv_damping
    tmap = ekf.TwistMap.of(cands, p_ref, damping)
    for qd in q_dot:
        direct = ekf.fit_object_twist(cands, p_ref, qd, damping)
        mapped = tmap.fit(p_ref, qd)
        np.testing.assert_allclose(mapped.xi, direct.xi, rtol=1e-10, atol=1e-14)
        assert abs(mapped.rel_residual - direct.rel_residual) < 1e-10
    exact = ekf.TwistMap.of(cands, p_ref, 0.0)
    p_moved = p_ref + np.array([0.004, -0.003, 0.002])
    for qd in q_dot + 0.3 * rng.normal(size=q_dot.shape):  # not rigid: a residual to keep
        direct = ekf.fit_object_twist(cands, p_moved, qd, 0.0)
        mapped = exact.fit(p_moved, qd)
        np.testing.assert_allclose(mapped.xi, direct.xi, rtol=1e-8, atol=1e-12)
        assert abs(mapped.rel_residual - direct.rel_residual) < 1e-9
    s = ekf.initial_state(0, X, 7, 0.02, 0.1, 0.1)
    cfg = EkfConfig()
    a = ekf.predict(s, q_dot[0], 1e-3, cands, cfg)
    b = ekf.predict(s, q_dot[0], 1e-3, tmap, cfg)
    np.testing.assert_allclose(b.X_PO, a.X_PO, rtol=0, atol=1e-15)
    np.testing.assert_allclose(b.P, a.P, rtol=1e-14)
    assert not b.P.flags.writeable and not b.X_PO.flags.writeable


def test_predict_ignores_squeezing_and_near_degenerate_rotations() -> None:
    """Two fingers squeezing a box from opposite sides move no object; three nearly collinear
    contacts do not make a large rotation out of small velocity differences."""
    p = np.zeros(3)
    c = np.array([[0.0, 0.02, 0.0], [0.0, -0.02, 0.0]])
    nrm = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    J = np.zeros((2, 3, 2))
    J[0, 1, 0], J[1, 1, 1] = -1.0, 1.0  # joint 0 moves finger 0 towards -y, joint 1 finger 1 +y
    squeeze = ContactCandidates(np.arange(2), np.zeros(2, int), c, c, nrm, np.zeros(2), J)
    assert ekf.fit_object_twist(squeeze, p, np.array([0.1, 0.1]), 1e-4).rel_residual > 0.9
    s = ekf.initial_state(0, np.eye(4), 2, 0.02, 0.1, 0.1)
    pred = ekf.predict(s, np.array([0.1, 0.1]), 0.01, squeeze, EkfConfig())
    np.testing.assert_array_equal(pred.X_PO, s.X_PO)
    # Three fingertips on a line along y (0.1 mm off it), moving along z by slightly different
    # amounts: the exact pseudo-inverse rotates about y hugely, the damped one does not.
    c3 = np.array([[0.0, -0.025, 0.0], [0.0001, 0.0, 0.0], [0.0, 0.025, 0.0]])
    J3 = np.zeros((3, 3, 3))
    J3[[0, 1, 2], 2, [0, 1, 2]] = 1.0
    line = ContactCandidates(np.arange(3), np.zeros(3, int), c3, c3, np.tile([0, 0, 1.0], (3, 1)),
                             np.zeros(3), J3)
    q_dot = np.array([0.01, 0.0102, 0.01])
    wild = ekf.object_twist(line, p, q_dot, 1e-12)
    tame = ekf.object_twist(line, p, q_dot, EkfConfig().pinv_damping)
    assert abs(wild[4]) > 1.0 and abs(tame[4]) < 0.01  # rad/s about y


def test_predict_follows_fingers_through_real_contacts(scenes) -> None:
    """Both gripper fingers slide +y together: the box (held between them) translates with them."""
    hand, box = scenes["gripper"], scenes["box"]
    q = np.array([BOX_HALF_M, BOX_HALF_M])
    s = ekf.initial_state(0, np.eye(4), 2, 0.02, 0.1, 1e-4)
    cands = contacts_from_gjk(hand, hand.new_workspace(), box, s.X_PO, q)
    assert len(cands) == 2
    v = 0.05  # m/s: left opens, right closes
    pred = ekf.predict(s, np.array([v, -v]), 0.01, cands, EkfConfig())
    np.testing.assert_allclose(pred.X_PO[:3, 3], [0.0, v * 0.01, 0.0], atol=1e-7)
    np.testing.assert_allclose(pred.X_PO[:3, :3], np.eye(3), atol=1e-9)


def _fd_check(hand: HandModel, obj: ObjectModel, X: np.ndarray, q_meas: np.ndarray,
              bias: np.ndarray, eps: float = 1e-6) -> int:
    """H of both models against central differences through ``contacts_from_gjk``; returns the
    number of candidates checked."""
    ws = hand.new_workspace()
    m = hand.nq
    cands = contacts_from_gjk(hand, ws, obj, X, q_meas - bias)
    H_n = ekf.contact_measurement(cands, X[:3, 3], MeasurementModel.NORMAL).H
    H_f = ekf.contact_measurement(cands, X[:3, 3], MeasurementModel.FULL).H
    X_PF = hand.link_poses(q_meas - bias, ws)
    # FULL: c_o and c_f as material points (fixed on the object and on the link), in the
    # contact frames of the linearisation point.
    T = ekf.contact_frames(cands.normal_P)
    c_o_O = fr.transform_points(fr.inverse(X), cands.c_o_P)
    c_f_F = np.array([fr.transform_points(fr.inverse(X_PF[li]), c[None])[0]
                      for li, c in zip(cands.link_index, cands.c_f_P, strict=True)])
    fd_n = np.zeros((len(cands), 6 + m))
    fd_f = np.zeros((3 * len(cands), 6 + m))
    ok = np.ones(len(cands), dtype=bool)
    for k in range(6 + m):
        hs_n, hs_f = [], []
        for sgn in (1.0, -1.0):
            delta = np.zeros(6 + m)
            delta[k] = sgn * eps
            Xk, bk = fr.retract(X, delta[:6]), bias + delta[6:]
            ck = contacts_from_gjk(hand, ws, obj, Xk, q_meas - bk)
            same = {(li, pi): d for li, pi, d in zip(ck.link_index, ck.piece_index,
                                                      ck.distance_m, strict=True)}
            d = [same.get((li, pi), np.nan) for li, pi in zip(cands.link_index,
                                                             cands.piece_index, strict=True)]
            hs_n.append(np.array(d))
            Xk_PF = hand.link_poses(q_meas - bk, ws)
            cf = np.array([fr.transform_points(Xk_PF[li], p[None])[0]
                           for li, p in zip(cands.link_index, c_f_F, strict=True)])
            hs_f.append((cf - fr.transform_points(Xk, c_o_O)).ravel())
        fd_n[:, k] = (hs_n[0] - hs_n[1]) / (2 * eps)
        fd_f[:, k] = (hs_f[0] - hs_f[1]) / (2 * eps)
        ok &= np.isfinite(fd_n[:, k])  # the nearest piece switched: not differentiable there
    fd_f = np.einsum("nij,njk->nik", T, fd_f.reshape(len(cands), 3, -1)).reshape(fd_f.shape)
    np.testing.assert_allclose(fd_f, H_f, atol=1e-6)
    np.testing.assert_allclose(fd_n[ok], H_n[ok], atol=2e-5)
    return int(ok.sum())


def test_H_matches_finite_differences_bias_fixture(scenes) -> None:
    hand, box = scenes["fixture"], scenes["box"]
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(4):
        X = fr.pose(fr.so3_exp(rng.normal(scale=0.03, size=3)), rng.normal(scale=0.002, size=3))
        q = rng.normal(scale=0.05, size=hand.nq)
        checked += _fd_check(hand, box, X, q, rng.normal(scale=0.02, size=hand.nq))
    assert checked >= 16


def test_H_matches_finite_differences_project_hand(project_grasp) -> None:
    hand, obj, q, X0 = project_grasp
    rng = np.random.default_rng(13)
    checked = 0
    for _ in range(3):
        X = fr.retract(X0, np.concatenate([rng.normal(scale=0.001, size=3),
                                           rng.normal(scale=0.01, size=3)]))
        checked += _fd_check(hand, obj, X, q + rng.normal(scale=0.01, size=hand.nq),
                             rng.normal(scale=0.01, size=hand.nq))
    assert checked >= 9


def test_constant_joint_bias_is_recovered(scenes) -> None:
    """Six pads fix the box, three fingertips touch it: the biases are observable."""
    hand, box = scenes["fixture"], scenes["box"]
    bias_true = np.radians([2.0, -1.5, 1.0])  # q_meas = q_true + bias, q_true = 0
    q_meas = bias_true.copy()
    X0 = fr.pose(fr.so3_exp(np.radians([0.5, -0.3, 0.4])), [0.002, -0.001, 0.0015])
    s = ekf.initial_state(0, X0, hand.nq, 0.02, math.radians(5), math.radians(5))
    # FULL's no-slip rows slow it down; the models are exact here: near-perfect contacts
    cfg = EkfConfig(measurement=MeasurementModel.NORMAL, sigma_contact_m=0.0005)
    ws = hand.new_workspace()
    for k in range(30):  # a still grasp: predict (Q only) and update, contacts re-run each step
        s = ekf.predict(s, np.zeros(hand.nq), 0.01, None, cfg)
        cands = contacts_from_gjk(hand, ws, box, s.X_PO, q_meas - s.bias_rad)
        assert len(cands) == 9, k
        s = ekf.update(s, cands, cfg)  # all nine touch (torque contacts: d >= 0 allowed)
    np.testing.assert_allclose(np.degrees(s.bias_rad), np.degrees(bias_true), atol=0.05)
    pos, rot = fr.pose_error(np.eye(4), s.X_PO)
    assert pos < 2e-4 and rot < math.radians(0.5)
    assert np.all(s.bias_std_rad < math.radians(0.5))


def test_update_gates_absurd_innovations(scenes) -> None:
    hand, box = scenes["gripper"], scenes["box"]
    q = np.array([BOX_HALF_M, BOX_HALF_M])
    # A confident estimate 15 mm off: the penetration is ~25 sigma, beyond the gate.
    s = ekf.initial_state(0, fr.pose(np.eye(3), [0, 0.015, 0]), 2, 0.0003, 0.01, 1e-5)
    cands = contacts_from_gjk(hand, hand.new_workspace(), box, s.X_PO, q)
    pen = cands.select(cands.distance_m < 0)
    res = ekf.update_with_info(s, pen, EkfConfig(gate_nis=400.0, sigma_contact_m=0.0005))
    assert not res.used.any() and res.nis[0] > 400.0
    np.testing.assert_array_equal(res.state.X_PO, s.X_PO)
    loose = ekf.update_with_info(s, pen, EkfConfig(gate_nis=1e6, sigma_contact_m=0.0005))
    assert loose.used.all() and loose.state.X_PO[1, 3] < 0.014


def test_update_never_takes_non_finite_values(scenes) -> None:
    hand, box = scenes["gripper"], scenes["box"]
    s = ekf.initial_state(0, fr.pose(np.eye(3), [0, 0.005, 0]), 2, 0.02, 0.1, 1e-4)
    cands = contacts_from_gjk(hand, hand.new_workspace(), box, s.X_PO, [BOX_HALF_M] * 2)
    bad = ContactCandidates(cands.link_index, cands.piece_index, cands.c_o_P,
                            cands.c_f_P * np.nan, cands.normal_P, cands.distance_m * np.nan,
                            cands.J)
    for model in MeasurementModel:
        res = ekf.update_with_info(s, bad, EkfConfig(measurement=model))
        assert res.state is s and not res.used.any()


def test_update_keeps_covariance_symmetric_positive_definite(project_grasp) -> None:
    hand, obj, q, X = project_grasp
    s = ekf.initial_state(0, X, hand.nq, 0.02, math.radians(5), math.radians(5))
    ws = hand.new_workspace()
    for model in MeasurementModel:
        cfg = EkfConfig(measurement=model, sigma_contact_m=1e-6)  # near-perfect: stresses P
        t = s
        for _ in range(20):
            cands = contacts_from_gjk(hand, ws, obj, t.X_PO, q - t.bias_rad)
            t = ekf.update(t, cands, cfg)
        np.testing.assert_array_equal(t.P, t.P.T)
        assert np.linalg.eigvalsh(t.P).min() >= cfg.eig_floor * 0.99


def test_config_validates_and_reads_mappings(tmp_path: Path) -> None:
    cfg = EkfConfig.from_mapping({"measurement": "full", "iterations": 2})
    assert cfg.measurement is MeasurementModel.FULL and cfg.iterations == 2
    with pytest.raises(ValueError, match="unknown EKF parameters"):
        EkfConfig.from_mapping({"sigma_contact": 1.0})
    with pytest.raises(ValueError, match="sigma_contact_m"):
        EkfConfig(sigma_contact_m=0.0)
    assert EkfConfig(update_rate_hz=None).update_period_ns == 0
    assert EkfConfig(update_rate_hz=100.0).update_period_ns == 10_000_000


def test_process_noise_is_cached_per_config_but_handed_out_fresh() -> None:
    cfg = EkfConfig()
    a = ekf.process_noise_diag(4, cfg)
    expect = np.r_[np.full(3, cfg.sigma_pos_rw_m**2), np.full(3, cfg.sigma_rot_rw_rad**2),
                   np.full(4, cfg.sigma_bias_rw_rad**2)]
    np.testing.assert_array_equal(a, expect)
    a[:] = -1.0  # the caller's own array: the cached one is untouched
    np.testing.assert_array_equal(ekf.process_noise_diag(4, cfg), expect)
    other = cfg.replace(sigma_pos_rw_m=2 * cfg.sigma_pos_rw_m)
    assert ekf.process_noise_diag(4, other)[0] == pytest.approx(4 * expect[0])
    s = ekf.initial_state(0, np.eye(4), 4, 0.01, 0.1, 0.1)
    pred = ekf.predict(s, np.zeros(4), 0.5, None, other)
    np.testing.assert_allclose(np.diag(pred.P) - np.diag(s.P),
                               0.5 * ekf.process_noise_diag(4, other), rtol=1e-9)
