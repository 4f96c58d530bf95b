"""What a real hand driver and camera would publish, made from the simulator's truth.

The simulator hands over true values (joint angles, actuator torques, rendered pixels, poses);
:class:`Driver` turns them into the messages of :mod:`graspstate.common.messages`, adding what a
real robot adds (the magnitudes beyond the paper's bias and noise come from the run's
:class:`~graspstate.services.sim.realism.RealismDraw`):

- joints: the encoder reading ``q_true + tau / k + bias + noise`` (``tau / k``: elastic joints,
  read on the motor side; 0 with rigid joints), quantised to the encoder step; one constant bias
  per joint drawn per seed (uniform in ``[-bias_max, +bias_max]``), white Gaussian noise;
- torques: the actuator torque on each joint (``qfrc_actuator``, N m) plus a constant offset per
  joint and white Gaussian noise;
- images: exposure gain, Gaussian pixel noise, then JPEG compression (``cv2.imencode``,
  deterministic);
- camera info: intrinsics ``K`` and the camera pose ``X_PC`` in the palm frame at capture, off the
  true one by the run's calibration error (``X_PC_true X_err``).

Each noise stream has its own generator spawned from the seed, so turning the camera off does not
change the joint noise, and the same seed gives the same messages.
"""

from __future__ import annotations

import json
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
    RunTruth,
    SceneInit,
)
from graspstate.services.sim import realism as rl
from graspstate.services.sim.variants import VariantDraw

F64 = NDArray[np.float64]

# Keys below the namespace, as in messages.KEYS; truth keys below truth/<namespace>/.
KEY_SCENE = "scene/init"
KEY_JOINTS = "hand/joint_state"
KEY_IMAGE = "camera/image"
KEY_INFO = "camera/info"
TRUTH_SAMPLES = "ground_truth"
TRUTH_RUN = "run"


@dataclass(frozen=True)
class DriverConfig:
    """Noise and rates of the simulated sensors (SI units; defaults after the paper's
    experiments, Section IV)."""

    joint_rate_hz: float = 200.0
    camera_rate_hz: float = 10.0
    truth_rate_hz: float = 100.0  # capped at the joint rate
    bias_max_rad: float = float(np.radians(3.0))  # |bias| <= this, uniform per joint
    q_noise_rad: float = float(np.radians(0.1))  # white noise std on q_meas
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
        for name in ("bias_max_rad", "q_noise_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} is {v}, expected >= 0")


def offset_pose(X_PO: F64, offset: F64) -> F64:
    """``X_PO`` moved by ``offset = (dx, dy, dz, rx, ry, rz)`` (m, rad) expressed in P: the
    translation is added, the rotation vector is applied on the left (the EKF's convention)."""
    return frames.retract(X_PO, np.asarray(offset, dtype=float))


class Driver:
    """Builds the driver-like messages for one run; keeps the per-key sequence counters."""

    def __init__(self, joint_names: list[str], config: DriverConfig, seed: int,
                 realism: rl.RealismDraw) -> None:
        config.check()
        self.joint_names = list(joint_names)
        self.config = config
        self.realism = realism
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
        """Encoder readings (rad, see the module docstring) and measured torques (N m), (n,)."""
        n = len(self.joint_names)
        r = self.realism
        noise = self._rng_q.normal(0.0, self.config.q_noise_rad, n)
        q = r.joint_reading(q_true_rad, tau_true_Nm, self.bias_rad, noise)
        tau = (np.asarray(tau_true_Nm, float) + r.torque_offset_Nm
               + self._rng_tau.normal(0.0, r.config.torque_noise_Nm, n))
        return JointState(stamp_ns=stamp_ns, seq=self._next_seq(KEY_JOINTS),
                          names=self.joint_names, q_rad=q.tolist(), tau_Nm=tau.tolist())

    def image(self, stamp_ns: int, rgb: NDArray[np.uint8], t_s: float = 0.0) -> Image:
        """A JPEG image message from a rendered RGB frame (H, W, 3) captured ``t_s`` seconds
        after the start (for the exposure wave), stamped at capture."""
        img = np.asarray(rgb, dtype=np.uint8)
        r = self.realism
        gain = r.exposure_gain(t_s)
        sigma = r.config.pixel_noise
        if sigma > 0.0 or gain != 1.0:
            # float32 throughout: a frame's noise costs ~12 ms instead of ~19 ms in float64.
            noisy = self._rng_px.standard_normal(img.shape, dtype=np.float32)
            noisy *= sigma
            noisy += img * np.float32(gain) if gain != 1.0 else img
            np.clip(noisy, 0.0, 255.0, out=noisy)
            img = np.rint(noisy).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[:, :, ::-1]),
                               [cv2.IMWRITE_JPEG_QUALITY, r.config.jpeg_quality])
        if not ok:
            raise RuntimeError("cv2.imencode failed to compress a frame")
        return Image(stamp_ns=stamp_ns, seq=self._next_seq(KEY_IMAGE), width=img.shape[1],
                     height=img.shape[0], encoding="jpeg", data=buf.tobytes())

    def camera_info(self, stamp_ns: int, width: int, height: int, K: F64,
                    X_PC_true: F64) -> CameraInfo:
        """Intrinsics ``K`` (3x3, px) and the calibrated camera pose (OpenCV axes) in P: the true
        ``X_PC_true`` times the run's calibration error."""
        return CameraInfo(stamp_ns=stamp_ns, seq=self._next_seq(KEY_INFO), width=width,
                          height=height, K=[float(v) for v in np.asarray(K).ravel()],
                          X_PC=Pose.from_matrix(np.asarray(X_PC_true) @ self.realism.X_CC_err))

    def ground_truth(self, stamp_ns: int, X_PO: F64, q_true_rad: F64,
                     contact_links: list[str], tau_true_Nm: F64) -> GroundTruth:
        """The truth for evaluation: object pose in P, true joints, biases, touching links, and
        the true joint torques (N m, before the torque sensors' offset and noise)."""
        return GroundTruth(stamp_ns=stamp_ns, seq=self._next_seq(TRUTH_SAMPLES),
                           X_PO=Pose.from_matrix(X_PO),
                           q_true_rad=np.asarray(q_true_rad, float).tolist(),
                           bias_rad=self.bias_rad.tolist(), contact_links=list(contact_links),
                           tau_true_Nm=np.asarray(tau_true_Nm, float).tolist())

    def run_truth(self, stamp_ns: int, scenario: str, variant: VariantDraw, seed: int,
                  object_points_O: F64, events: list[dict[str, object]],
                  tag_X_OT: list[F64]) -> RunTruth:
        """What this run's world and sensors are, against what the estimator is told."""
        r = self.realism
        names = self.joint_names
        return RunTruth(
            stamp_ns=stamp_ns, seq=self._next_seq(TRUTH_RUN), scenario=scenario,
            variant=variant.variant, seed=seed, realism=r.config.name,
            placement_dxy_m=[float(v) for v in variant.placement_dxy_m],
            placement_yaw_rad=variant.placement_yaw_rad,
            closing_speed_factor=variant.closing_speed_factor,
            motion_amplitude_factor=variant.motion_amplitude_factor,
            motion_timing_factor=variant.motion_timing_factor,
            posture_offset_rad=[float(variant.posture_offset_rad.get(n, 0.0)) for n in names],
            object_scale=r.object_scale.tolist(),
            object_shape_field=[*r.shape_waves_per_m.ravel().tolist(),
                                *r.shape_phases_rad.tolist(), r.shape_amplitude_m],
            object_shape_rms_m=r.shape_rms_m(object_points_O),
            link_length_error_m=r.link_length_error_m.tolist(),
            joint_stiffness_Nm_per_rad=float(r.config.joint_stiffness_Nm_per_rad),
            encoder_step_rad=r.encoder_step_rad, torque_offset_Nm=r.torque_offset_Nm.tolist(),
            torque_noise_Nm=float(r.config.torque_noise_Nm),
            camera_pose_error=Pose.from_matrix(r.X_CC_err),
            exposure_gain_wave=[float(v) for v in r.exposure_wave],
            pixel_noise=float(r.config.pixel_noise), jpeg_quality=r.config.jpeg_quality,
            appearance_json=r.appearance_json(), events_json=json.dumps(events),
            tag_X_OT=[Pose.from_matrix(X) for X in tag_X_OT])
