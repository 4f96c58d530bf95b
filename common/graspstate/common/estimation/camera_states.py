"""Camera extrinsics as filter states: the hand-eye calibration's error, estimated online.

A camera's ``X_PC`` comes from a calibration a few millimetres and tenths of a degree off, the
same error in every image. Fused as if exact, the pixels pull the object to where the wrong
calibration sees it (on the reporting set: 4.5 mm median terminal error with AprilTags, 1.5 mm
with the true calibration). With ``EkfConfig.sigma_camera_pos_m`` > 0 each camera gets six
states, a correction ``c = (p, theta)`` (m, rad) of its reported pose:

    X_PC = X_PC_reported T(c),    T(c) = [[Exp(theta), p], [0, 1]],

additive in ``c`` (it stays at millimetres and tenths of a degree), constant (no process noise),
with the prior ``N(0, diag(sigma_pos^2 I, sigma_rot^2 I))`` the user's calibration accuracy. The
contacts tie the object to the hand, the pixels tie it to the camera; where both see the same
direction the filter can tell the calibration's error from the object's, and as the object
moves in the hand more directions become visible.

A point ``y`` in the reported camera frame is at ``x_C = T(c)^-1 y = Exp(theta)^T (y - p)`` in the
corrected one, so ``d x_C / d p = -Exp(theta)^T`` and ``d x_C / d theta = [x_C]x J_r(theta)``
(``J_r`` the right Jacobian of SO(3): ``Exp(theta + d) = Exp(theta) Exp(J_r d)`` to first order),
and ``d pixel / d c`` is ``d pixel / d x_C`` times those.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import frames
from graspstate.common.vision.camera import PinholeCamera

F64 = NDArray[np.float64]


def correction_pose(c: ArrayLike) -> F64:
    """``T(c)`` (4, 4) of a correction ``c = (p, theta)`` (6,)."""
    c = np.asarray(c, dtype=float)
    return frames.pose(frames.so3_exp(c[3:]), c[:3])


def corrected_camera(camera: PinholeCamera, c: ArrayLike) -> PinholeCamera:
    """``camera`` with ``X_PC = X_PC_reported T(c)``."""
    return dataclasses.replace(camera, X_PC=camera.X_PC @ correction_pose(c))


def right_jacobian(theta: ArrayLike) -> F64:
    """``J_r(theta)`` (3, 3) of SO(3)."""
    t = np.asarray(theta, dtype=float)
    th2 = float(t @ t)
    W = frames.skew(t)
    if th2 < 1e-12:
        return np.eye(3) - 0.5 * W + W @ W / 6.0
    th = math.sqrt(th2)
    return (np.eye(3) - (1.0 - math.cos(th)) / th2 * W
            + (th - math.sin(th)) / (th2 * th) * W @ W)


def extrinsic_jacobian(corrected: PinholeCamera, c: ArrayLike, X_PO: ArrayLike,
                       points_O: ArrayLike) -> F64:
    """``d pixel / d c`` (n, 2, 6) of the object points ``points_O`` (n, 3) at ``X_PO``, for a
    camera already corrected by ``c`` (:func:`corrected_camera`); zero rows for points behind
    it."""
    c = np.asarray(c, dtype=float)
    x_C = corrected.points_C(np.asarray(X_PO, dtype=float), points_O)
    d_uv = corrected.pixel_jacobian(x_C)  # (n, 2, 3)
    d_xC = np.empty((len(x_C), 3, 6))
    d_xC[:, :, :3] = -frames.so3_exp(c[3:]).T
    J_r = right_jacobian(c[3:])
    for i, x in enumerate(x_C):
        d_xC[i, :, 3:] = frames.skew(x) @ J_r
    return d_uv @ d_xC
