"""Pinhole cameras: projection of object points into pixels and its Jacobian (Pfanne et al.,
Eq. 24-25).

Conventions (:mod:`graspstate.common.frames`): the camera frame ``C`` is OpenCV's (z along the
optical axis, x right, y down); pixels are OpenCV's (``u`` to the right, ``v`` down, the centre
of the top-left pixel at (0, 0)); ``K`` maps ``x_C`` to homogeneous pixels. ``X_PC`` is the
camera's pose in the palm frame P (a CameraInfo carries it: a camera fixed in the world moves in
P as the arm moves, so each CameraInfo stamps its own ``X_PC``). Distortion is not modelled: the
images are taken to be rectified (a non-empty ``distortion`` is rejected, not ignored).

The Jacobian is with respect to the EKF's pose error ``delta = (dp, dtheta)`` (p = p_ref + dp,
R = Exp(dtheta) R_ref, :mod:`graspstate.common.estimation.ekf`): a point ``x_O`` sits at
``p_P = p + R x_O`` and moves by ``d p_P = dp - [R x_O]x dtheta``. Joint biases do not enter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import frames
from graspstate.common.messages import CameraInfo

F64 = NDArray[np.float64]

# Points closer to the image plane than this (m) do not project (behind or at the camera).
MIN_DEPTH_M = 1e-3


def look_at(eye_P: ArrayLike, target_P: ArrayLike, up_P: ArrayLike = (0.0, 0.0, 1.0)) -> F64:
    """``X_PC`` (4, 4) of a camera at ``eye_P`` looking at ``target_P`` (m, in P), OpenCV axes:
    z towards the target, y down, i.e. ``-up_P`` as near as the view direction allows."""
    eye, target = np.asarray(eye_P, dtype=float), np.asarray(target_P, dtype=float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, -np.asarray(up_P, dtype=float))
    x /= np.linalg.norm(x)
    return frames.pose(np.column_stack([x, np.cross(z, x), z]), eye)


@dataclass(frozen=True)
class PinholeCamera:
    """One calibrated camera: ``K`` (3, 3), ``X_PC`` (4, 4), the image size in pixels and an id
    (the camera's key suffix, e.g. ``"scene"``)."""

    camera_id: str
    K: F64
    X_PC: F64
    width: int
    height: int

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(f"camera {self.camera_id}: K must be a finite 3x3 matrix")
        if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], (0.0, 0.0, 1.0))):
            raise ValueError(f"camera {self.camera_id}: K must have fx, fy > 0 and a last row "
                             f"(0, 0, 1), got {K.tolist()}")
        X = np.asarray(self.X_PC, dtype=float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ValueError(f"camera {self.camera_id}: X_PC must be a finite 4x4 pose")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "X_PC", X)

    @classmethod
    def from_info(cls, camera_id: str, info: CameraInfo) -> PinholeCamera:
        """From a CameraInfo message; ``ValueError`` naming the camera if it has distortion."""
        if any(abs(c) > 0.0 for c in info.distortion):
            raise ValueError(f"camera {camera_id}: distortion {list(info.distortion)} is not "
                             "modelled; publish rectified images with zero distortion")
        return cls(camera_id, np.asarray(info.K, dtype=float).reshape(3, 3),
                   info.X_PC.matrix(),
                   info.width, info.height)

    @property
    def X_CP(self) -> F64:
        return frames.inverse(self.X_PC)

    def project(self, X_PO: ArrayLike, points_O: ArrayLike) -> tuple[F64, F64]:
        """Pixels (n, 2) and depths ``z_C`` (n,, m) of object points ``points_O`` (n, 3) with
        the object at ``X_PO``. Points with ``z_C < MIN_DEPTH_M`` get NaN pixels."""
        x_C = self.points_C(np.asarray(X_PO, dtype=float), points_O)
        z = x_C[:, 2]
        ok = z >= MIN_DEPTH_M
        uv = np.full((len(z), 2), np.nan)
        h = x_C[ok] @ self.K.T
        uv[ok] = h[:, :2] / h[:, 2:3]
        return uv, z

    def projection_jacobian(self, X_PO: ArrayLike, points_O: ArrayLike) -> F64:
        """``d pixel / d delta`` (n, 2, 6) at ``X_PO`` (module docstring); zero rows for points
        that do not project."""
        X = np.asarray(X_PO, dtype=float)
        pts = np.atleast_2d(np.asarray(points_O, dtype=float))
        r_P = pts @ X[:3, :3].T  # R x_O: the point from the object origin, in P
        d_uv = self.pixel_jacobian(self.points_C(X, pts))  # (n, 2, 3)
        R_CP = self.X_CP[:3, :3]
        out = np.empty((len(pts), 2, 6))
        for i in range(len(pts)):
            out[i] = d_uv[i] @ (R_CP @ np.hstack([np.eye(3), -frames.skew(r_P[i])]))
        return out

    def pixel_jacobian(self, x_C: ArrayLike) -> F64:
        """``d pixel / d x_C`` (n, 2, 3) at camera-frame points ``x_C`` (n, 3) m, i.e.
        ``(K[:2] - uv K[2]) / h_z`` with ``h = K x_C``; zero for points nearer than
        ``MIN_DEPTH_M``."""
        x = np.atleast_2d(np.asarray(x_C, dtype=float))
        out = np.zeros((len(x), 2, 3))
        ok = x[:, 2] >= MIN_DEPTH_M
        h = x[ok] @ self.K.T
        uv = h[:, :2] / h[:, 2:3]
        hz = h[:, 2, None, None]
        out[ok] = (self.K[None, :2, :] - uv[:, :, None] * self.K[None, 2:3, :]) / hz
        return out

    def in_image(self, uv: ArrayLike, margin_px: float = 0.0) -> NDArray[np.bool_]:
        """Which pixels (n, 2) lie inside the image, ``margin_px`` from its border (NaN: no)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        with np.errstate(invalid="ignore"):
            return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= self.width - 0.5 - margin_px)
                    & (uv[:, 1] >= -0.5 + margin_px)
                    & (uv[:, 1] <= self.height - 0.5 - margin_px))

    def points_C(self, X_PO: F64, points_O: ArrayLike) -> F64:
        """Object points ``points_O`` (n, 3) in the camera frame C (m) with the object at
        ``X_PO``."""
        pts = np.atleast_2d(np.asarray(points_O, dtype=float))
        if pts.shape[1] != 3:
            raise ValueError(f"points_O must be (n, 3), got {pts.shape}")
        X_CO = self.X_CP @ X_PO
        return pts @ X_CO[:3, :3].T + X_CO[:3, 3]
