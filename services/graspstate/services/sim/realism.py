"""How far the simulated world is from what the estimator is told: model mismatch and sensors.

``graspstate sim --realism none|paper|harsh`` picks a :class:`RealismConfig`; each run draws its
own values (:class:`RealismDraw`) from the run's seed (as a lab's next calibration, object and
hand would differ), and the recording's ``truth/<ns>/run`` message (RunTruth) carries them.

| knob | none | paper | harsh | the real thing it imitates |
|---|---|---|---|---|
| object scale, per axis | 0 | ±1.5 % | ±3 % | a mesh scanned or modelled from a catalogue size |
| object shape error | 0 | 2 mm | 4 mm | a squeezed bottle, moulding seams, a rough CAD model |
| hand link lengths | 0 | ±0.5 mm | ±1 mm | manufacturing and assembly tolerance |
| joint stiffness | rigid | 60 N m/rad | 25 N m/rad | tendon or SEA joints, motor-side encoders |
| encoder resolution | exact | 12 bit/rev | 10 bit/rev | absolute magnetic encoders |
| torque offset (std) | 0 | 0.02 N m | 0.05 N m | strain-gauge drift after a warm-up |
| torque noise (std) | 0.02 N m | 0.02 N m | 0.05 N m | strain gauges |
| camera pose in CameraInfo | exact | 2 mm, 0.3° | 5 mm, 1° | hand-eye calibration error |
| pixel noise (grey levels) | 1 | 2 | 4 | sensor noise |
| exposure gain wave | 0 | ±10 % | ±25 % | auto-exposure, flicker, clouds |
| JPEG quality | 80 | 80 | 60 | compressed camera streams |
| object print, table texture, a distractor | off | on | on | labels, a lab bench, clutter |

Joint noise (0.1°) and the per-joint bias (±3°) are the same at every level: they are the
paper's model, which the estimator estimates. ``none`` reproduces the ideal sensors of the first
recordings exactly.

Conventions: SI units, radians; W is the world (z up), P the palm, O the object, C the camera
(OpenCV axes). The object mismatch maps a model point ``x`` (in O) to the simulated point
``diag(s) x + w(x) d(x)``, ``d_i(x) = A sin(k_i . x + phi_i)``: smooth (wavelengths 8-16 cm), the
same map for collision pieces, visual parts and tag positions, so the simulated object is one
rigid body whose frame O is the truth the recording reports. ``A`` is capped at a tenth of the
object's smallest half-extent (a pen does not bulge by 2 mm). ``w`` fades the shape error out
towards the face the object stands on (``with_base``: the lowest ``BASE_FADE_M`` along the
world's vertical at the start), so a bottle keeps a flat base and stands as its model does, and
around each AprilTag (``with_flat_spots``), so a tag stays a flat sticker on the surface; the
scene then sets the simulated object down where the model's lowest point was.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames

F64 = NDArray[np.float64]

_WAVELENGTH_M = (0.08, 0.16)
_EXPOSURE_PERIOD_S = (4.0, 12.0)
_SHAPE_CAP = 0.1  # the amplitude is at most this share of the smallest half-extent
BASE_FADE_M = 0.015  # the shape error grows from 0 at the base to full over this height


@dataclass(frozen=True)
class RealismConfig:
    """The magnitudes of one realism level (see the module's table); 0 switches a knob off."""

    name: str
    object_scale_max: float = 0.0  # |s_i - 1| <= this, uniform per axis
    object_shape_amplitude_m: float = 0.0
    link_length_max_m: float = 0.0  # uniform per joint
    joint_stiffness_Nm_per_rad: float = 0.0  # 0: rigid joints
    encoder_bits: int = 0  # counts per revolution = 2**bits; 0: no quantisation
    torque_offset_sigma_Nm: float = 0.0
    torque_noise_Nm: float = 0.02
    camera_pos_sigma_m: float = 0.0
    camera_rot_sigma_rad: float = 0.0
    pixel_noise: float = 1.0
    exposure_amplitude: float = 0.0
    jpeg_quality: int = 80
    object_print: bool = False
    table_texture: bool = False
    distractor: bool = False

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        for name, value in asdict(self).items():
            if isinstance(value, float) and not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"realism {self.name}: {name} is {value}, expected >= 0")
        if self.object_scale_max >= 0.5 or self.exposure_amplitude >= 1.0:
            raise ValueError(f"realism {self.name}: scale or exposure change of 50 % or more")
        if not 0 <= self.encoder_bits <= 24:
            raise ValueError(f"realism {self.name}: encoder_bits {self.encoder_bits}, "
                             "expected 0..24")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"realism {self.name}: jpeg_quality {self.jpeg_quality}, "
                             "expected 1..100")

    def with_only(self, knob: str) -> RealismConfig:
        """``none`` with this level's value of one knob (to measure what each knob costs)."""
        if knob not in KNOBS:
            raise ValueError(f"unknown realism knob {knob!r}; expected one of {', '.join(KNOBS)}")
        base = asdict(LEVELS["none"])
        for f in KNOBS[knob]:
            base[f] = getattr(self, f)
        base["name"] = f"{self.name}:{knob}"
        return RealismConfig(**base)


LEVELS: dict[str, RealismConfig] = {
    "none": RealismConfig("none"),
    "paper": RealismConfig(
        "paper", object_scale_max=0.015, object_shape_amplitude_m=0.002,
        link_length_max_m=0.0005, joint_stiffness_Nm_per_rad=60.0, encoder_bits=12,
        torque_offset_sigma_Nm=0.02, torque_noise_Nm=0.02, camera_pos_sigma_m=0.002,
        camera_rot_sigma_rad=float(np.radians(0.3)), pixel_noise=2.0, exposure_amplitude=0.10,
        jpeg_quality=80, object_print=True, table_texture=True, distractor=True),
    "harsh": RealismConfig(
        "harsh", object_scale_max=0.03, object_shape_amplitude_m=0.004,
        link_length_max_m=0.001, joint_stiffness_Nm_per_rad=25.0, encoder_bits=10,
        torque_offset_sigma_Nm=0.05, torque_noise_Nm=0.05, camera_pos_sigma_m=0.005,
        camera_rot_sigma_rad=float(np.radians(1.0)), pixel_noise=4.0, exposure_amplitude=0.25,
        jpeg_quality=60, object_print=True, table_texture=True, distractor=True),
}
REALISM_NAMES = tuple(LEVELS)
# Knob name -> the RealismConfig fields it sets (for RealismConfig.with_only).
KNOBS: dict[str, tuple[str, ...]] = {
    "object_scale": ("object_scale_max",),
    "object_shape": ("object_shape_amplitude_m",),
    "link_lengths": ("link_length_max_m",),
    "elastic_joints": ("joint_stiffness_Nm_per_rad",),
    "encoder_quantisation": ("encoder_bits",),
    "torque_errors": ("torque_offset_sigma_Nm", "torque_noise_Nm"),
    "camera_extrinsics": ("camera_pos_sigma_m", "camera_rot_sigma_rad"),
    "image": ("pixel_noise", "exposure_amplitude", "jpeg_quality"),
    "appearance": ("object_print", "table_texture", "distractor"),
}


def level(name: str) -> RealismConfig:
    """The realism level called ``name`` (one of :data:`REALISM_NAMES`), or ``LEVEL:KNOB`` for
    ``none`` plus that level's value of one knob (e.g. ``paper:elastic_joints``)."""
    base, _, knob = name.partition(":")
    if base not in LEVELS:
        raise ValueError(f"unknown realism level {base!r}; expected one of "
                         f"{', '.join(REALISM_NAMES)} (or LEVEL:KNOB, knobs: {', '.join(KNOBS)})")
    return LEVELS[base].with_only(knob) if knob else LEVELS[base]


@dataclass(frozen=True)
class RealismDraw:
    """The values one run drew (SI units; joint arrays in the hand's joint order)."""

    config: RealismConfig
    object_scale: F64  # (3,)
    shape_waves_per_m: F64  # (3, 3): row i is k_i
    shape_phases_rad: F64  # (3,)
    shape_amplitude_m: float  # as applied (after the cap)
    link_length_error_m: F64  # (nq,)
    torque_offset_Nm: F64  # (nq,)
    X_CC_err: F64  # (4, 4): reported camera pose in the true camera frame
    exposure_wave: tuple[float, float, float]  # amplitude, period (s), phase (rad)
    appearance: dict[str, Any] = field(default_factory=dict)  # filled by the scene builder
    # The base the shape error fades out towards: unit "up" in O and the base's height along it
    # (m); None: no fade (see with_base).
    base_up_O: F64 | None = None
    base_height_m: float = 0.0
    # Spheres (centres (k, 3) in O, radii (k,) m) inside which the shape error is zero: the
    # printed tags stay flat and on the surface, as stickers on a real object do.
    flat_centres_O: F64 | None = None
    flat_radii_m: F64 | None = None

    def with_flat_spots(self, centres_O: F64, radii_m: F64) -> RealismDraw:
        """This draw with no shape error within ``radii_m`` of ``centres_O`` (fading out over
        ``BASE_FADE_M`` beyond)."""
        return dataclasses.replace(self, flat_centres_O=np.asarray(centres_O, float).reshape(-1, 3),
                                   flat_radii_m=np.asarray(radii_m, float).ravel())

    def with_base(self, R_WO: F64, points_O: F64) -> RealismDraw:
        """This draw with the shape error faded out at the object's lowest points along the
        world's vertical (``R_WO`` the object's start orientation, ``points_O`` its vertices)."""
        up_O = np.asarray(R_WO, float).T @ np.array([0.0, 0.0, 1.0])
        height = float(np.min(np.asarray(points_O, float) @ up_O))
        return dataclasses.replace(self, base_up_O=up_O, base_height_m=height)

    def _shape(self, x: F64) -> F64:
        d = self.shape_amplitude_m * np.sin(x @ self.shape_waves_per_m.T + self.shape_phases_rad)
        if self.base_up_O is not None:
            a = np.clip((x @ self.base_up_O - self.base_height_m) / BASE_FADE_M, 0.0, 1.0)
            d = d * (a * a * (3.0 - 2.0 * a))[:, None]
        if self.flat_centres_O is not None and self.flat_radii_m is not None:
            for c, r in zip(self.flat_centres_O, self.flat_radii_m, strict=True):
                a = np.clip((np.linalg.norm(x - c, axis=1) - r) / BASE_FADE_M, 0.0, 1.0)
                d = d * (a * a * (3.0 - 2.0 * a))[:, None]
        return d

    @property
    def encoder_step_rad(self) -> float:
        bits = self.config.encoder_bits
        return 2.0 * np.pi / (1 << bits) if bits else 0.0

    def deform(self, points_O: F64) -> F64:
        """Model points (n, 3) in O -> the simulated object's points (n, 3) in O."""
        x = np.asarray(points_O, float)
        return x * self.object_scale + self._shape(x)

    def deform_pose(self, X_OT: F64) -> F64:
        """A frame on the object surface (tag) carried along: its origin mapped, axes kept."""
        X = np.array(X_OT, float)
        X[:3, 3] = self.deform(X[None, :3, 3])[0]
        return X

    def joint_reading(self, q_true_rad: F64, tau_Nm: F64, bias_rad: F64, noise_rad: F64) -> F64:
        """What the encoders read (nq,): the motor-side angle ``q + tau / k`` of an elastic joint,
        plus bias and noise, quantised to the encoder step."""
        k = self.config.joint_stiffness_Nm_per_rad
        q = np.asarray(q_true_rad, float) + bias_rad + noise_rad
        if k > 0.0:
            q = q + np.asarray(tau_Nm, float) / k
        step = self.encoder_step_rad
        return np.round(q / step) * step if step > 0.0 else q

    def exposure_gain(self, t_s: float) -> float:
        """Image brightness factor at time ``t_s`` since the start."""
        a, period, phase = self.exposure_wave
        return 1.0 + a * float(np.sin(2.0 * np.pi * t_s / period + phase)) if a else 1.0

    def shape_rms_m(self, points_O: F64) -> float:
        """RMS of the shape error (without the scale) over ``points_O`` (n, 3)."""
        x = np.asarray(points_O, float)
        d = self._shape(x)
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if len(x) else 0.0

    def appearance_json(self) -> str:
        return json.dumps(self.appearance, sort_keys=True)


def draw(config: RealismConfig, rng: np.random.Generator, nq: int,
         object_half_extent_m: float) -> RealismDraw:
    """One run's values of ``config``. Every value is drawn even when its knob is off (then
    scaled by zero), so switching one knob on does not change what the others draw."""
    config.check()
    u = rng.uniform(-1.0, 1.0, 3)
    scale = 1.0 + config.object_scale_max * u
    directions = rng.normal(size=(3, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    wavelengths = rng.uniform(*_WAVELENGTH_M, 3)
    waves = directions * (2.0 * np.pi / wavelengths)[:, None]
    phases = rng.uniform(0.0, 2.0 * np.pi, 3)
    amplitude = min(config.object_shape_amplitude_m, _SHAPE_CAP * object_half_extent_m)
    links = config.link_length_max_m * rng.uniform(-1.0, 1.0, nq)
    offsets = config.torque_offset_sigma_Nm * rng.normal(size=nq)
    dp = config.camera_pos_sigma_m * rng.normal(size=3)
    dr = config.camera_rot_sigma_rad * rng.normal(size=3)
    X_err = frames.pose(frames.so3_exp(dr), dp)
    period = float(rng.uniform(*_EXPOSURE_PERIOD_S))
    phase = float(rng.uniform(0.0, 2.0 * np.pi))
    return RealismDraw(config, scale, waves, phases, float(amplitude), links, offsets, X_err,
                       (config.exposure_amplitude, period, phase))


def lift_onto_surface(X_OT: F64, half_edge_m: float, triangles_O: F64,
                      clearance_m: float = 3e-4) -> F64:
    """``X_OT`` moved out along the tag's outward normal (``-z_T``) until its centre and corners
    lie at least ``clearance_m`` outside ``triangles_O`` (n, 3, 3), the simulated surface: a
    coarse face whose corners the shape error moved must not cover the sticker."""
    X = np.array(X_OT, float)
    out = -X[:3, 2]
    R = X[:3, :3]
    spots = [X[:3, 3] + R @ np.array([sx, sy, 0.0]) * half_edge_m
             for sx, sy in ((0, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))]
    tri = np.asarray(triangles_O, float)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    need = -np.inf
    for spot in spots:
        # Rays from 3 cm outside inwards (Moller-Trumbore over every triangle): the first hit
        # is the outer surface over this spot of the tag.
        o, d = spot + 0.03 * out, -out
        h = np.cross(d, e2)
        a = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(a) > 1e-12
        f = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
        sv = o - tri[:, 0]
        u = f * np.einsum("ij,ij->i", sv, h)
        q = np.cross(sv, e1)
        v = f * (q @ d)
        t = f * np.einsum("ij,ij->i", e2, q)
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < 0.06)
        if hit.any():
            need = max(need, 0.03 - float(t[hit].min()))  # surface height over the spot
    if need > -clearance_m:
        X[:3, 3] = X[:3, 3] + (need + clearance_m) * out
    return X
