"""Camera extrinsics as filter states (graspstate.common.estimation.camera_states)."""

from __future__ import annotations

import numpy as np

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.camera_states import (
    corrected_camera,
    extrinsic_jacobian,
    right_jacobian,
)
from graspstate.common.estimation.pixel_update import PixelUpdateConfig, _rows, pixel_update
from graspstate.common.vision.camera import PinholeCamera, look_at

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
CAMERA = PinholeCamera("cam", K, look_at(np.array([0.3, 0.05, 0.1]), np.zeros(3)), 640, 480)
POINTS_O = np.array([[0.02, y, z] for y in (-0.01, 0.01) for z in (-0.01, 0.01)]
                    + [[y, 0.02, z] for y in (-0.01, 0.01) for z in (-0.01, 0.01)])
X_PO = fr.pose(fr.so3_exp([0.1, -0.2, 0.3]), [0.01, -0.005, 0.02])
C = np.array([0.002, -0.001, 0.0015, 0.004, -0.006, 0.003])  # a correction: mm and ~0.3 deg


def _state_with_camera(c: np.ndarray = C) -> ekf.EkfState:
    s = ekf.with_camera(ekf.initial_state(0, X_PO, 2, 0.01, 0.05, 1e-3), "cam", 0.003, 0.005)
    return ekf.EkfState(s.stamp_ns, s.X_PO, s.bias_rad, s.P, s.camera_ids, c)


def test_right_jacobian_against_finite_differences() -> None:
    theta, eps = np.array([0.3, -0.2, 0.5]), 1e-6
    Jr = right_jacobian(theta)
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        # Exp(theta + d) = Exp(theta) Exp(J_r d): the column is Log(Exp(theta)^T Exp(theta + d))
        col = fr.so3_log(fr.so3_exp(theta).T @ fr.so3_exp(theta + d)) / eps
        np.testing.assert_allclose(Jr[:, i], col, atol=1e-6)
    np.testing.assert_allclose(right_jacobian(np.zeros(3)), np.eye(3))


def test_pixel_rows_of_the_camera_states_against_finite_differences() -> None:
    """d pixel / d delta of the whole error state (pose, biases, camera), each column by central
    differences of the projection at ``state ⊕ eps e_i``."""
    state = _state_with_camera()
    _, H, visible = _rows(state, CAMERA, POINTS_O)
    assert visible.all()
    n, eps = state.P.shape[0], 1e-7
    assert n == 6 + 2 + 6 and H.shape == (len(POINTS_O), 2, n)
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        up = _rows(ekf.apply_delta(state, d, state.P), CAMERA, POINTS_O)[0]
        down = _rows(ekf.apply_delta(state, -d, state.P), CAMERA, POINTS_O)[0]
        np.testing.assert_allclose(H[:, :, i], (up - down) / (2 * eps), atol=2e-3,
                                   err_msg=f"column {i}")
    assert np.abs(H[:, :, 6:8]).max() == 0.0  # joint biases do not enter a pixel
    assert np.abs(H[:, :, 8:]).max() > 100.0  # px per m / rad: the camera states do


def test_a_correction_moves_the_camera_as_stated() -> None:
    cam = corrected_camera(CAMERA, C)
    expected = CAMERA.X_PC @ fr.pose(fr.so3_exp(C[3:]), C[:3])
    np.testing.assert_allclose(cam.X_PC, expected)
    J = extrinsic_jacobian(cam, C, X_PO, POINTS_O)
    assert J.shape == (len(POINTS_O), 2, 6) and np.isfinite(J).all()


def test_a_miscalibrated_camera_is_learned_where_the_contacts_hold_the_object() -> None:
    """The object held exactly (a tight prior, as many contacts give), the camera 3 mm and
    0.3 deg off its report: fusing the pixels moves the correction to the error and leaves
    the object where it is; with the calibration taken as exact the object moves instead."""
    err = np.array([0.003, -0.002, 0.002, 0.004, -0.003, 0.005])
    truth = corrected_camera(CAMERA, err)
    pixels, _ = truth.project(X_PO, POINTS_O)
    tight = ekf.initial_state(0, X_PO, 2, 2e-4, 1e-3, 1e-3)
    learned = pixel_update(ekf.with_camera(tight, "cam", 0.005, 0.01), CAMERA, pixels, POINTS_O,
                           PixelUpdateConfig(sigma_px=0.5, iterations=5))
    assert learned.skipped is None
    moved = np.linalg.norm(learned.state.X_PO[:3, 3] - X_PO[:3, 3])
    assert moved < 5e-4
    # the correction explains the pixels (from one view of a small object a camera shift and
    # a camera turn look alike, so it need not equal the error itself)
    seen = corrected_camera(CAMERA, learned.state.camera_err).project(learned.state.X_PO,
                                                                      POINTS_O)[0]
    assert np.abs(seen - pixels).max() < 0.5
    exact = pixel_update(ekf.initial_state(0, X_PO, 2, 0.01, 0.05, 1e-3), CAMERA, pixels,
                         POINTS_O, PixelUpdateConfig(sigma_px=0.5, iterations=5))
    assert np.linalg.norm(exact.state.X_PO[:3, 3] - X_PO[:3, 3]) > 2e-3
