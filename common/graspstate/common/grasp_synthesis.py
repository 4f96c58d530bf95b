"""Synthetic grasps of any hand and object, for tests and benchmarks (no simulator).

Two ways to a state where links touch the object, both deterministic:

- :func:`palm_grasp`: the object lies on the palm (whose frame follows
  :mod:`graspstate.common.frames`: z out of the inner face, fingers along +x), long axis across
  it, and every joint closes towards its limit until a link beyond it touches
  (:func:`palm_placement`, :func:`close_hand`);
- :func:`grid_touching_state`: joints at a fraction of their range, the object (not rotated)
  on a grid around the links, for hands whose palm frame follows no convention.

And data around such a state: :func:`squeeze_torques` (torques pressing the touching links in),
:func:`joint_stream` (JointState messages), :func:`scene_init` (a SceneInit with the paper's
initial uncertainty), :func:`write_synthetic_recording` (an MCAP recording with ground truth).
Units SI; poses ``X_PO`` (4, 4) of the object in the palm frame P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation.contacts import (
    ContactCandidates,
    broad_phase,
    contacts_from_gjk,
)
from graspstate.common.messages import GroundTruth, JointState, Pose, SceneInit, truth_key
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingWriter

F64 = NDArray[np.float64]

# The paper's initial uncertainty (Section IV): 2 cm, 5 deg, 5 deg of joint bias.
PAPER_SIGMA_POS_M = 0.02
PAPER_SIGMA_ROT_RAD = math.radians(5.0)
PAPER_SIGMA_BIAS_RAD = math.radians(5.0)


def palm_placement(hand: HandModel, obj: ObjectModel, x_m: float = 0.02,
                   y_m: float = -0.01) -> F64:
    """``X_PO``: the object lying on the palm's inner face (+z of P), 1 mm above the palm's
    geometry, its long axis ``z_O`` across the palm (``-y_P``), its thinner side (``y_O``) along
    ``z_P``, centred at ``(x_m, y_m)`` in P."""
    R = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    v = np.asarray(obj.mesh_vertices)
    half_y = 0.5 * float(v[:, 1].max() - v[:, 1].min())
    mid_y = 0.5 * float(v[:, 1].max() + v[:, 1].min())
    ws = hand.new_workspace()
    X_PF = hand.link_poses(np.zeros(hand.nq), ws)
    root = [i for i, lk in enumerate(hand.links)
            if hand.pin_model.frames[lk.frame_id].parentJoint == 0]
    top = max((float(np.max(fr.transform_points(X_PF[i], hand.links[i].vertices_F[k])[:, 2]))
               for i in root for k in range(len(hand.links[i].shapes))), default=0.0)
    return fr.pose(R, [x_m, y_m, top + half_y - mid_y + 0.001])


def close_hand(hand: HandModel, obj: ObjectModel, X_PO: F64, *, step_rad: float = 0.01,
               max_iters: int = 600) -> F64:
    """Joints (nq,) closing on the object at ``X_PO``: from 0, each joint moves by ``step_rad``
    per iteration towards its closed value (0 for joints with symmetric limits, such as
    abduction; 95 % of the upper limit otherwise) until a link it moves penetrates the object."""
    model = hand.pin_model
    sym = np.isclose(hand.q_lower, -hand.q_upper)
    q_closed = np.where(sym, 0.0, 0.95 * np.asarray(hand.q_upper))
    parent = [model.frames[lk.frame_id].parentJoint for lk in hand.links]
    # moves[j, l]: joint j (pinocchio joint j + 1) is on the path from the root to link l.
    moves = np.array([[j + 1 in model.supports[p] for p in parent] for j in range(hand.nq)])
    ws = hand.new_workspace()
    q = np.zeros(hand.nq)
    for _ in range(max_iters):
        cands = contacts_from_gjk(hand, ws, obj, X_PO, q)
        touching = np.zeros(len(hand.links), dtype=bool)
        touching[cands.link_index[cands.distance_m < 0.0]] = True
        free = ~moves[:, touching].any(axis=1) & (np.abs(q_closed - q) > 1e-12)
        if not free.any():
            break
        q[free] += np.clip(q_closed[free] - q[free], -step_rad, step_rad)
    return q


@dataclass(frozen=True)
class GraspFixture:
    """A grasp-like state: joints (nq,), object pose (4, 4) in P, and its candidates."""

    q_rad: F64
    X_PO: F64
    cands: ContactCandidates


def palm_grasp(hand: HandModel, obj: ObjectModel) -> GraspFixture:
    """:func:`palm_placement` then :func:`close_hand` (deterministic)."""
    X_PO = palm_placement(hand, obj)
    q = close_hand(hand, obj, X_PO)
    return GraspFixture(q, X_PO, contacts_from_gjk(hand, hand.new_workspace(), obj, X_PO, q))


def squeeze_torques(cands: ContactCandidates, force_N: float = 8.0,
                    touch_m: float = 0.0005) -> F64:
    """Joint torques (nq,) that press every candidate closer than ``touch_m`` into the object
    with ``force_N`` along its inward normal: ``tau = sum_i J_i^T (-force n_i)``."""
    near = cands.distance_m < touch_m
    lam = -force_N * cands.normal_P[near]
    return np.einsum("nij,ni->j", cands.J[near], lam)


def joint_stream(hand: HandModel, fx: GraspFixture, steps: int, rate_hz: float, seed: int = 0,
                 noise_rad: float = math.radians(0.05), motion_rad: float = 0.01,
                 ) -> list[JointState]:
    """Joint states around the grasp: a slow common closing/opening of ``motion_rad`` amplitude
    (1 Hz), white noise, and the squeeze torques; stamps from 1 s at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    tau = squeeze_torques(fx.cands).tolist()
    names = list(hand.joint_names)
    period = 1.0 / rate_hz
    out = []
    for k in range(steps):
        q = (fx.q_rad + motion_rad * math.sin(2 * math.pi * k * period)
             + rng.normal(0.0, noise_rad, hand.nq))
        out.append(JointState(stamp_ns=10**9 + round(k * period * 1e9), seq=k, names=names,
                              q_rad=[float(v) for v in q], tau_Nm=tau))
    return out


def grid_touching_state(hand: HandModel, obj: ObjectModel, *, max_distance_m: float = 0.01,
                     ) -> tuple[F64, F64]:
    """A ``(q_rad, X_PO)`` where several links touch the object, for any hand and object.

    Joints at 20, 35 or 50 % of their range (0 where unbounded); the object (not rotated) on a
    1 cm grid around the centroid of the link spheres. Picks the state with the most links
    penetrating less than 5 mm, minus those penetrating deeper (ties: the most candidates).
    """
    lo, hi = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    bounded = np.isfinite(lo) & np.isfinite(hi)
    ws = hand.new_workspace()
    best: tuple[tuple[int, int, int], F64, F64] | None = None
    for frac in (0.2, 0.35, 0.5):
        q = np.where(bounded, lo + frac * (hi - lo), 0.0)
        X_PF = hand.link_poses(q, ws)
        centers = X_PF[:, :3, 3] + np.einsum("lij,lj->li", X_PF[:, :3, :3],
                                             [lk.center_F for lk in hand.links])
        for offset in np.ndindex(7, 7, 7):
            X = np.eye(4)
            X[:3, 3] = centers.mean(axis=0) + 0.01 * (np.array(offset) - 3)
            if broad_phase(hand, obj, X_PF, X, max_distance_m)[0].size == 0:
                continue
            d = contacts_from_gjk(hand, ws, obj, X, q, max_distance_m=max_distance_m).distance_m
            good, deep = int(np.sum((d < 0.0) & (d > -0.005))), int(np.sum(d <= -0.005))
            score = (good - deep, good, d.size)
            if best is None or score > best[0]:
                best = (score, q, X)
    if best is None:
        raise ValueError(f"no grasp-like state found for {hand.name} and {obj.name}")
    return best[1], best[2]


def scene_init(hand_model: str | Path, object_model: str | Path, joint_names: list[str],
               X_PO_init: F64, *, stamp_ns: int = 0, scenario: str = "synthetic",
               sigma_pos_m: float = PAPER_SIGMA_POS_M, sigma_rot_rad: float = PAPER_SIGMA_ROT_RAD,
               sigma_bias_rad: float = PAPER_SIGMA_BIAS_RAD) -> SceneInit:
    """A SceneInit naming the models (a name or a path each) with the initial estimate
    ``X_PO_init`` and its standard deviations (default: the paper's)."""
    return SceneInit(stamp_ns=stamp_ns, scenario=scenario, hand_model=str(hand_model),
                     object_model=str(object_model), joint_names=list(joint_names),
                     X_PO_init=Pose.from_matrix(X_PO_init), sigma_pos_m=sigma_pos_m,
                     sigma_rot_rad=sigma_rot_rad, sigma_bias_rad=sigma_bias_rad)


def write_synthetic_recording(path: Path, hand: HandModel, obj: ObjectModel, fx: GraspFixture,
                              duration_s: float = 5.0, rate_hz: float = 200.0,
                              truth_rate_hz: float = 100.0,
                              init_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.01),
                              ) -> Path:
    """A recording of the grasp ``fx`` (object still, :func:`joint_stream` joints and torques)
    with ground truth, the initial estimate offset by ``init_offset_m`` (m, in P)."""
    X0 = fx.X_PO.copy()
    X0[:3, 3] += init_offset_m
    stream = joint_stream(hand, fx, round(duration_s * rate_hz), rate_hz, motion_rad=0.0)
    every = max(1, round(rate_hz / truth_rate_hz))
    zeros = [0.0] * hand.nq
    with RecordingWriter(path) as w:
        w.write("graspstate/scene/init",
                scene_init(hand.urdf_path, obj.directory, list(hand.joint_names), X0,
                           stamp_ns=stream[0].stamp_ns, scenario="bench"))
        for k, js in enumerate(stream):
            w.write("graspstate/hand/joint_state", js)
            if k % every == 0:
                w.write(truth_key("graspstate", "ground_truth"), GroundTruth(
                    stamp_ns=js.stamp_ns, X_PO=Pose.from_matrix(fx.X_PO),
                    q_true_rad=[float(v) for v in fx.q_rad], bias_rad=zeros))
    return path
