"""Pinhole projection (Eq. 24-25) and its Jacobian against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from graspstate.common import frames
from graspstate.common.messages import CameraInfo, Pose
from graspstate.common.vision.camera import PinholeCamera

K = np.array([[600.0, 0.5, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])


def camera() -> PinholeCamera:
    # 40 cm in front of the palm, looking back at it along -x_P
    R_PC = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns x, y, z_C
    R_PC = frames.so3_exp([0.05, -0.1, 0.02]) @ R_PC
    return PinholeCamera("scene", K, frames.pose(R_PC, [0.4, 0.02, 0.05]), 640, 480)


def test_projection_matches_the_pinhole_equations() -> None:
    cam = camera()
    X_PO = frames.pose(frames.so3_exp([0.2, 0.1, -0.3]), [0.08, 0.01, 0.04])
    pts = np.array([[0.0, 0.0, 0.0], [0.02, -0.01, 0.05], [-0.03, 0.02, -0.04]])
    uv, z = cam.project(X_PO, pts)
    x_C = frames.transform_points(cam.X_CP @ X_PO, pts)
    assert np.allclose(z, x_C[:, 2])
    assert np.allclose(uv[:, 0], (K[0, 0] * x_C[:, 0] + K[0, 1] * x_C[:, 1]) / x_C[:, 2] + K[0, 2])
    assert np.allclose(uv[:, 1], K[1, 1] * x_C[:, 1] / x_C[:, 2] + K[1, 2])
    assert cam.in_image(uv).all()


def test_projection_jacobian_against_finite_differences() -> None:
    cam = camera()
    rng = np.random.default_rng(3)
    for _ in range(5):
        p_PO = rng.normal(0, 0.03, 3) + np.array([0.08, 0.0, 0.04])
        X_PO = frames.pose(frames.so3_exp(rng.normal(0, 0.5, 3)), p_PO)
        pts = rng.normal(0, 0.04, (6, 3))
        J = cam.projection_jacobian(X_PO, pts)
        eps = 1e-7
        for k in range(6):
            d = np.zeros(6)
            d[k] = eps
            up, _ = cam.project(frames.retract(X_PO, d), pts)
            um, _ = cam.project(frames.retract(X_PO, -d), pts)
            fd = (up - um) / (2 * eps)
            assert np.allclose(J[:, :, k], fd, rtol=1e-5, atol=1e-4), k


def test_points_behind_the_camera_do_not_project() -> None:
    cam = camera()
    X_PO = frames.pose(np.eye(3), [0.5, 0.0, 0.0])  # beyond the camera, which looks along -x_P
    uv, z = cam.project(X_PO, [[0.0, 0.0, 0.0]])
    assert z[0] < 0 and np.isnan(uv).all() and not cam.in_image(uv).any()
    assert not cam.projection_jacobian(X_PO, [[0.0, 0.0, 0.0]]).any()


def test_from_camera_info_and_bad_calibrations_name_the_camera() -> None:
    info = CameraInfo(stamp_ns=1, width=640, height=480, K=K.ravel().tolist(),
                      X_PC=Pose.from_matrix(camera().X_PC))
    cam = PinholeCamera.from_info("wrist", info)
    assert np.allclose(cam.X_PC, camera().X_PC) and cam.camera_id == "wrist"
    with pytest.raises(ValueError, match="camera wrist: distortion"):
        PinholeCamera.from_info("wrist", CameraInfo(
            stamp_ns=1, width=640, height=480, K=K.ravel().tolist(), X_PC=info.X_PC,
            distortion=[0.1, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="camera c: K must have fx, fy > 0"):
        PinholeCamera("c", np.diag([600.0, -600.0, 1.0]), np.eye(4), 640, 480)
