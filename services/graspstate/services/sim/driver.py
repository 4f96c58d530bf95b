"""What a real hand driver and camera would publish, made from the simulator's truth.

The simulator hands over true values (joint angles, actuator torques, rendered pixels, poses);
:class:`Driver` turns them into the messages of :mod:`graspstate.common.messages`, adding what a
real robot adds:

- joints: ``q_meas = q_true + bias + noise`` with one constant bias per joint drawn per seed
  (uniform in ``[-bias_max, +bias_max]``) and white Gaussian noise;
- torques: the actuator torque on each joint (``qfrc_actuator``, N m) plus white Gaussian noise;
- images: Gaussian pixel noise, then JPEG compression (``cv2.imencode``, deterministic);
- camera info: intrinsics ``K`` and the camera pose ``X_PC`` in the palm frame at capture.

Each noise stream has its own generator spawned from the seed, so turning the camera off does not
change the joint noise, and the same seed gives the same messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames
from graspstate.common.messages import (
    CameraInfo,
    GroundTruth,
    Image,
    JointState,
    Pose,
    SceneInit,
)

F64 = NDArray[np.float64]

# Keys below the namespace, as in messages.KEYS.
KEY_SCENE = "scene/init"
KEY_JOINTS = "hand/joint_state"
KEY_IMAGE = "camera/image"
KEY_INFO = "camera/info"
KEY_TRUTH = "sim/ground_truth"


@dataclass(frozen=True)
class DriverConfig:
    """Noise and rates of the simulated sensors (SI units; defaults after the paper's
    experiments, Section IV)."""

    joint_rate_hz: float = 200.0
    camera_rate_hz: float = 10.0
    truth_rate_hz: float = 100.0  # capped at the joint rate
    bias_max_rad: float = float(np.radians(3.0))  # |bias| <= this, uniform per joint
    q_noise_rad: float = float(np.radians(0.1))  # white noise std on q_meas
    tau_noise_Nm: float = 0.02  # white noise std on tau
    pixel_noise: float = 1.0  # white noise std in grey levels (0..255) before JPEG
    jpeg_quality: int = 80
    # What the estimator is told about its initial uncertainty (paper Sec. IV-A).
    sigma_pos_m: float = 0.02
    sigma_rot_rad: float = float(np.radians(5.0))
    sigma_bias_rad: float = float(np.radians(5.0))

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        for name in ("joint_rate_hz", "camera_rate_hz", "truth_rate_hz"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} is {v}, expected a positive rate")
        for name in ("bias_max_rad", "q_noise_rad", "tau_noise_Nm", "pixel_noise"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} is {v}, expected >= 0")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality is {self.jpeg_quality}, expected 1..100")


def offset_pose(X_PO: F64, offset: F64) -> F64:
    """``X_PO`` moved by ``offset = (dx, dy, dz, rx, ry, rz)`` (m, rad) expressed in P: the
    translation is added, the rotation vector is applied on the left (the EKF's convention)."""
    return frames.retract(X_PO, np.asarray(offset, dtype=float))


class Driver:
    """Builds the driver-like messages for one run; keeps the per-key sequence counters."""

    def __init__(self, joint_names: list[str], config: DriverConfig, seed: int) -> None:
        config.check()
        self.joint_names = list(joint_names)
        self.config = config
        bias_ss, q_ss, tau_ss, px_ss = np.random.SeedSequence(seed).spawn(4)
        n = len(self.joint_names)
        self.bias_rad: F64 = np.random.default_rng(bias_ss).uniform(
            -config.bias_max_rad, config.bias_max_rad, n)
        self._rng_q = np.random.default_rng(q_ss)
        self._rng_tau = np.random.default_rng(tau_ss)
        self._rng_px = np.random.default_rng(px_ss)
        self._seq: dict[str, int] = {}

    def _next_seq(self, key: str) -> int:
        s = self._seq.get(key, 0)
        self._seq[key] = s + 1
        return s

    def scene_init(self, stamp_ns: int, scenario: str, hand_model: str, object_model: str,
                   X_PO_init: F64) -> SceneInit:
        """The estimator's start: models, the initial estimate ``X_PO_init`` (P) and sigmas."""
        c = self.config
        return SceneInit(stamp_ns=stamp_ns, seq=self._next_seq(KEY_SCENE), scenario=scenario,
                         hand_model=hand_model, object_model=object_model,
                         joint_names=self.joint_names, X_PO_init=Pose.from_matrix(X_PO_init),
                         sigma_pos_m=c.sigma_pos_m, sigma_rot_rad=c.sigma_rot_rad,
                         sigma_bias_rad=c.sigma_bias_rad)

    def joint_state(self, stamp_ns: int, q_true_rad: F64, tau_true_Nm: F64) -> JointState:
        """Measured joints ``q_true + bias + noise`` (rad) and noisy torques (N m), shape (n,)."""
        n = len(self.joint_names)
        q = (np.asarray(q_true_rad, float) + self.bias_rad
             + self._rng_q.normal(0.0, self.config.q_noise_rad, n))
        tau = (np.asarray(tau_true_Nm, float)
               + self._rng_tau.normal(0.0, self.config.tau_noise_Nm, n))
        return JointState(stamp_ns=stamp_ns, seq=self._next_seq(KEY_JOINTS),
                          names=self.joint_names, q_rad=q.tolist(), tau_Nm=tau.tolist())

    def image(self, stamp_ns: int, rgb: NDArray[np.uint8]) -> Image:
        """A JPEG image message from a rendered RGB frame (H, W, 3) stamped at capture."""
        img = np.asarray(rgb, dtype=np.uint8)
        if self.config.pixel_noise > 0.0:
            # float32 throughout: a frame's noise costs ~12 ms instead of ~19 ms in float64.
            noisy = self._rng_px.standard_normal(img.shape, dtype=np.float32)
            noisy *= self.config.pixel_noise
            noisy += img
            np.clip(noisy, 0.0, 255.0, out=noisy)
            img = np.rint(noisy).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[:, :, ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality])
        if not ok:
            raise RuntimeError("cv2.imencode failed to compress a frame")
        return Image(stamp_ns=stamp_ns, seq=self._next_seq(KEY_IMAGE), width=img.shape[1],
                     height=img.shape[0], encoding="jpeg", data=buf.tobytes())

    def camera_info(self, stamp_ns: int, width: int, height: int, K: F64,
                    X_PC: F64) -> CameraInfo:
        """Intrinsics ``K`` (3x3, px) and the camera pose ``X_PC`` (OpenCV axes) in P."""
        return CameraInfo(stamp_ns=stamp_ns, seq=self._next_seq(KEY_INFO), width=width,
                          height=height, K=[float(v) for v in np.asarray(K).ravel()],
                          X_PC=Pose.from_matrix(X_PC))

    def ground_truth(self, stamp_ns: int, X_PO: F64, q_true_rad: F64,
                     contact_links: list[str]) -> GroundTruth:
        """The truth for evaluation: object pose in P, true joints, biases, touching links."""
        return GroundTruth(stamp_ns=stamp_ns, seq=self._next_seq(KEY_TRUTH),
                           X_PO=Pose.from_matrix(X_PO),
                           q_true_rad=np.asarray(q_true_rad, float).tolist(),
                           bias_rad=self.bias_rad.tolist(), contact_links=list(contact_links))
