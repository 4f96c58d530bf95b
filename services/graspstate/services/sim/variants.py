"""Variants of an experiment: runs that differ in what happened, not only in sensor noise.

``graspstate sim SCENARIO --variant K``: K = 0 is the scenario as written (the shipped run); any
other K seeds one draw (:func:`draw_variant`) of

- the object's placement on the table: ±10 mm in the table plane, ±15° about the vertical
  through its origin (uniform);
- the closing speed: the keyframes from the start of the closing to ``held_from_s`` played
  ``closing_speed_factor`` ∈ [0.7, 1.3] times as fast;
- the grasp posture: every joint target offset by a constant ∈ [-3°, +3°];
- the in-hand motion (the scenario's ``motion_window``, if any): its posture change scaled by
  ``motion_amplitude_factor`` ∈ [0.75, 1.25] and its duration by ``motion_timing_factor``
  ∈ [0.75, 1.25].

The times a scenario states (``held_from_s``, ``lift_from_s``, ``windows``) go through the same
time warp as the keyframes, so the experiment's checks
(:mod:`graspstate.services.sim.experiment_checks`) judge a variant by its own phases. The draw
depends only on K; sensor noise and biases come from ``--seed``, independently.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames
from graspstate.services.sim.scenarios import Keyframe, Scenario

F64 = NDArray[np.float64]

PLACEMENT_MAX_M = 0.010
YAW_MAX_RAD = float(np.radians(15.0))
CLOSING_SPEED_RANGE = (0.7, 1.3)
POSTURE_OFFSET_MAX_RAD = float(np.radians(3.0))
MOTION_RANGE = (0.75, 1.25)
_SALT = 0x7A71A  # keeps variant draws apart from any seed-based stream


@dataclass(frozen=True)
class VariantDraw:
    """The true-motion changes of one variant (SI units; see the module docstring)."""

    variant: int
    placement_dxy_m: tuple[float, float] = (0.0, 0.0)
    placement_yaw_rad: float = 0.0
    closing_speed_factor: float = 1.0
    motion_amplitude_factor: float = 1.0
    motion_timing_factor: float = 1.0
    posture_offset_rad: Mapping[str, float] = field(default_factory=dict)


def draw_variant(k: int, joint_names: list[str]) -> VariantDraw:
    """Variant ``k``'s draw (``k = 0``: no change)."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ValueError(f"variant {k!r}: expected an integer >= 0")
    if k == 0:
        return VariantDraw(0)
    rng = np.random.default_rng([k, _SALT])
    dxy = rng.uniform(-PLACEMENT_MAX_M, PLACEMENT_MAX_M, 2)
    yaw = float(rng.uniform(-YAW_MAX_RAD, YAW_MAX_RAD))
    speed = float(rng.uniform(*CLOSING_SPEED_RANGE))
    amplitude = float(rng.uniform(*MOTION_RANGE))
    timing = float(rng.uniform(*MOTION_RANGE))
    offsets = rng.uniform(-POSTURE_OFFSET_MAX_RAD, POSTURE_OFFSET_MAX_RAD, len(joint_names))
    return VariantDraw(k, (float(dxy[0]), float(dxy[1])), yaw, speed, amplitude, timing,
                       {n: float(v) for n, v in zip(joint_names, offsets, strict=True)})


def _segment_map(t0: float, t1: float, factor: float) -> Callable[[float], float]:
    """Time warp stretching ``[t0, t1]`` by ``factor`` (times after it shift, before it stay)."""
    def warp(t: float) -> float:
        if t <= t0:
            return t
        if t <= t1:
            return t0 + (t - t0) * factor
        return t + (t1 - t0) * (factor - 1.0)
    return warp


def closing_start_s(sc: Scenario) -> float:
    """The last keyframe time before ``held_from_s`` at which the hand still holds its first
    posture (the closing starts there)."""
    first = dict(sc.keyframes[0].posture)
    start = sc.keyframes[0].t_s
    for kf in sc.keyframes:
        if kf.t_s >= sc.held_from_s:
            break
        if dict(kf.posture) == first:
            start = kf.t_s
    return start


def apply_variant(sc: Scenario, v: VariantDraw) -> Scenario:
    """``sc`` as variant ``v`` plays it (``v.variant == 0``: ``sc`` itself)."""
    if v.variant == 0:
        return sc
    close = _segment_map(closing_start_s(sc), sc.held_from_s, 1.0 / v.closing_speed_factor)
    window = sc.windows.get(sc.motion_window) if sc.motion_window else None

    def warp(t: float) -> float:
        t = close(t)
        if window is None:
            return t
        w0, w1 = close(window[0]), close(window[1])
        return _segment_map(w0, w1, v.motion_timing_factor)(t)

    keyframes = []
    ref: dict[str, float] | None = None
    for kf in sc.keyframes:
        posture = dict(kf.posture)
        if window is not None and kf.t_s <= window[0]:
            ref = posture  # the target at the window's start
        elif window is not None and kf.t_s <= window[1] and ref is not None:
            names = set(posture) | set(ref)
            posture = {n: ref.get(n, 0.0) + v.motion_amplitude_factor
                       * (posture.get(n, 0.0) - ref.get(n, 0.0)) for n in names}
        joints = set(posture) | set(v.posture_offset_rad)
        posture = {n: posture.get(n, 0.0) + v.posture_offset_rad.get(n, 0.0)
                   for n in sorted(joints)}
        keyframes.append(Keyframe(warp(kf.t_s), posture, kf.arm_W))
    windows = {name: (warp(a), warp(b)) for name, (a, b) in sc.windows.items()}
    end = max(sc.duration_s, keyframes[-1].t_s)
    return dataclasses.replace(
        sc, X_WO=place_object(sc.X_WO, v), keyframes=tuple(keyframes),
        held_from_s=warp(sc.held_from_s), lift_from_s=warp(sc.lift_from_s), windows=windows,
        duration_s=end)


def place_object(X_WO: F64, v: VariantDraw) -> F64:
    """The object's start pose moved in the table plane and turned about the world vertical
    through its origin (W: z up)."""
    R = frames.matrix_from_rpy([0.0, 0.0, v.placement_yaw_rad]) @ X_WO[:3, :3]
    p = X_WO[:3, 3] + np.array([v.placement_dxy_m[0], v.placement_dxy_m[1], 0.0])
    return frames.pose(R, p)
