"""The ``vision-pnp`` baseline: the object pose from each image's AprilTag corners alone.

Per feature set, OpenCV's ``solvePnP`` (iterative, from the corners' object points ``x_O`` and
pixels) gives ``X_CO``; with the camera's ``X_PC`` that is ``X_PO = X_PC X_CO``. No filter, no
fingers: the last solved pose is held while the tag is hidden, the recording's initial estimate
before the first solution. It is what a lab without in-hand localisation gets from a tag
tracker, and the comparison the camera modes have to beat where the tag is seen.

The pose covariance it reports is the initial one, unchanged (a PnP solution has none of its
own here): its NEES is not meaningful and is not reported as such.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.estimator import FeatureOutcome, StepStats
from graspstate.common.messages import FeatureSet, GraspEstimate, JointState, Pose, SceneInit
from graspstate.common.vision.camera import PinholeCamera

F64 = NDArray[np.float64]
MODE = "vision-pnp"
MIN_POINTS = 4  # solvePnP's iterative method needs four correspondences


def solve_pnp(camera: PinholeCamera, pixels_px: F64, points_O: F64) -> F64 | None:
    """``X_PO`` (4, 4) from (n, 2) pixels of (n, 3) object points, or None when it fails."""
    import cv2  # the vision extra

    if len(points_O) < MIN_POINTS:
        return None
    ok, rvec, tvec = cv2.solvePnP(np.ascontiguousarray(points_O, dtype=np.float64),
                                  np.ascontiguousarray(pixels_px, dtype=np.float64),
                                  camera.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    X_CO = fr.pose(fr.so3_exp(np.ravel(rvec)), np.ravel(tvec))
    return camera.X_PC @ X_CO


class PnpBaseline:
    """Steps like :class:`~graspstate.common.estimation.estimator.GraspEKF` (``advance``,
    ``step``, ``fuse_features``, ``state``, ``stats``) so that evaluation runs it as a mode."""

    def __init__(self, scene: SceneInit, m_joints: int) -> None:
        X0 = fr.pose(fr.matrix_from_quat_wxyz(scene.X_PO_init.quat_wxyz), scene.X_PO_init.p_m)
        self._init = ekf.initial_state(0, X0, m_joints, scene.sigma_pos_m, scene.sigma_rot_rad,
                                       scene.sigma_bias_rad)
        self._X = X0
        self._state: ekf.EkfState | None = None
        self._seq = 0
        self.stats = StepStats()
        self.solved = 0
        self.failed = 0

    @property
    def state(self) -> ekf.EkfState | None:
        return self._state

    def advance(self, js: JointState) -> bool:
        if self._state is not None and js.stamp_ns <= self._state.stamp_ns:
            self.stats.out_of_order += 1
            return False
        self.stats.accepted += 1
        self._state = ekf.EkfState(js.stamp_ns, self._X, self._init.bias_rad, self._init.P)
        return True

    def step(self, js: JointState) -> GraspEstimate | None:
        if not self.advance(js):
            return None
        st = self._state
        assert st is not None
        self._seq += 1
        return GraspEstimate(stamp_ns=st.stamp_ns, seq=self._seq, mode=MODE,
                             X_PO=Pose.from_matrix(st.X_PO),
                             pose_covariance=st.P[:6, :6].ravel().tolist(),
                             bias_rad=st.bias_rad.tolist(), bias_std_rad=st.bias_std_rad.tolist(),
                             contacts=[], flags=["vision_only"],
                             feature_sets_fused=self.stats.feature_sets)

    def fuse_features(self, camera: PinholeCamera, features: FeatureSet) -> FeatureOutcome:
        if features.source != "apriltag":
            return FeatureOutcome("ignored", reason="vision-pnp uses AprilTag corners only")
        X = solve_pnp(camera, np.asarray(features.pixels_px, dtype=float).reshape(-1, 2),
                      np.asarray(features.points_O, dtype=float).reshape(-1, 3))
        if X is None:
            self.failed += 1
            return FeatureOutcome("skipped", reason="solvePnP failed")
        self.solved += 1
        self.stats.feature_sets += 1
        # Held from now on: a baseline has no history to place a late solution in.
        self._X = X
        if self._state is not None:
            self._state = ekf.EkfState(self._state.stamp_ns, X, self._state.bias_rad,
                                       self._state.P)
        return FeatureOutcome("fused", fused=len(features.pixels_px) // 2)
