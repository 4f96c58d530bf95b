"""Benchmarks of the fusion step and of offline replay (the core of ``graspstate bench``).

- :func:`grasp_like_state`: a grasp of an object by any hand whose palm frame follows
  :mod:`graspstate.common.frames` (z out of the inner face, fingers along +x): the object lies on
  the palm, long axis across it, and every joint closes towards its limit until a link beyond it
  touches (:func:`close_hand`).
- :func:`time_fusion_steps`: per-step times of ``GraspEKF.step`` (``joints+torque``, every joint
  state fused) on a joint stream around that grasp, and of its parts: contacts (GJK with the
  forward kinematics and Jacobians inside), of which forward kinematics + Jacobians, the torque
  stage, and the EKF linear algebra (predict + update).
- :func:`time_apriltag_detection`: per-image time of the AprilTag detector on a recording's
  camera images (JPEG decoding not included).
- :func:`replay_speed`: offline evaluation speed (x real time) of one mode on a recording; a
  synthetic one (:func:`write_synthetic_recording`, the grasp held still with joint noise) when no
  shipped recording exists.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import ContactCandidates, contacts_from_gjk
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import evaluate_recording
from graspstate.common.messages import GroundTruth, JointState, Pose, SceneInit
from graspstate.common.recording import RecordingWriter

F64 = NDArray[np.float64]
SHIPPED_RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def _pose_msg(X: F64) -> Pose:
    return Pose(p_m=[float(v) for v in X[:3, 3]],
                quat_wxyz=[float(v) for v in fr.quat_wxyz_from_matrix(X[:3, :3])])


def palm_placement(hand: Any, obj: Any, x_m: float = 0.02, y_m: float = -0.01) -> F64:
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


def close_hand(hand: Any, obj: Any, X_PO: F64, *, step_rad: float = 0.01,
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


def grasp_like_state(hand: Any, obj: Any) -> GraspFixture:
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


def joint_stream(hand: Any, fx: GraspFixture, steps: int, rate_hz: float, seed: int = 0,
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


def _stats_us(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1e6
    return {"median_us": round(float(np.median(a)), 1),
            "p99_us": round(float(np.percentile(a, 99)), 1)}


def scene_for(hand: Any, obj: Any, X_PO_init: F64, stamp_ns: int = 0,
              scenario: str = "bench") -> SceneInit:
    """A SceneInit for ``hand``/``obj`` with the paper's initial uncertainty (2 cm, 5 deg)."""
    return SceneInit(stamp_ns=stamp_ns, scenario=scenario, hand_model=str(hand.urdf_path),
                     object_model=str(obj.directory), joint_names=list(hand.joint_names),
                     X_PO_init=_pose_msg(X_PO_init), sigma_pos_m=0.02,
                     sigma_rot_rad=math.radians(5.0), sigma_bias_rad=math.radians(5.0))


def time_fusion_steps(hand: Any, obj: Any, fx: GraspFixture, steps: int = 2000,
                      rate_hz: float = 1000.0, config: EkfConfig | None = None) -> dict[str, Any]:
    """Median and p99 (us) of one fusion step and of its parts (see the module docstring);
    every joint state is fused (``update_rate_hz`` None), one update iteration unless
    ``config`` says otherwise."""
    cfg = (config or EkfConfig(iterations=1)).replace(update_rate_hz=None)
    stream = joint_stream(hand, fx, steps + 1, rate_hz)
    f = GraspEKF(hand, obj, scene_for(hand, obj, fx.X_PO), Mode.JOINTS_TORQUE, cfg,
                 contact_messages=False)
    f.step(stream[0])
    total, contacts, kin, torque, linalg, n_used = [], [], [], [], [], []
    ws = hand.new_workspace()
    clock = time.perf_counter
    for prev, js in itertools.pairwise(stream):
        state = f.state
        assert state is not None
        q = np.asarray(js.q_rad) - state.bias_rad
        tau = np.asarray(js.tau_Nm)
        t0 = clock()
        cands = contacts_from_gjk(hand, ws, obj, state.X_PO, q, max_distance_m=cfg.max_distance_m)
        t1 = clock()
        hand.link_poses(q, ws)
        hand.point_jacobians(ws, cands.link_index, cands.c_f_P)  # as contacts_from_gjk does
        t2 = clock()
        used, _ = f.select_contacts(cands, tau)
        t3 = clock()
        dt = (js.stamp_ns - prev.stamp_ns) * 1e-9
        q_dot = (np.asarray(js.q_rad) - np.asarray(prev.q_rad)) / dt
        prior = ekf.predict(state, q_dot, dt, used, cfg)
        ekf.update(prior, used, cfg, at=ekf.EkfState(prior.stamp_ns, state.X_PO, state.bias_rad,
                                                     prior.P))
        t4 = clock()
        f.step(js)
        t5 = clock()
        contacts.append(t1 - t0)
        kin.append(t2 - t1)
        torque.append(t3 - t2)
        linalg.append(t4 - t3)
        total.append(t5 - t4)
        n_used.append(len(used))
    return {"step": _stats_us(total), "contacts": _stats_us(contacts),
            "kinematics_jacobians": _stats_us(kin), "torque": _stats_us(torque),
            "ekf_linalg": _stats_us(linalg), "steps": steps, "iterations": cfg.iterations,
            "candidates": len(fx.cands), "contacts_used_mean": round(float(np.mean(n_used)), 2),
            "fusion_rate": f.stats.fused}


def time_apriltag_detection(path: Path, max_images: int = 250) -> dict[str, Any]:
    """Median and p99 (ms) of ``AprilTagDetector.detect`` (tag36h11, default settings) per
    camera image of the recording ``path`` (up to ``max_images``, each decoded by cv2 to grey
    first, not timed), with the image size and the mean number of tags found."""
    import cv2

    from graspstate.common.recording import RecordingReader
    from graspstate.common.vision.apriltag import AprilTagDetector

    images = []
    with RecordingReader(path) as reader:
        for rec in reader.messages(["camera/image"]):
            msg = rec.message
            if msg is None or msg.encoding not in ("jpeg", "png"):
                continue
            gray = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
            if gray is not None:
                images.append(gray)
            if len(images) >= max_images:
                break
    if not images:
        raise ValueError(f"{path}: no JPEG or PNG camera images")
    times, tags = [], []
    with AprilTagDetector() as detector:
        detector.detect(images[0])  # the first call builds the decode tables: not timed
        for gray in images:
            t0 = time.perf_counter()
            tags.append(len(detector.detect(gray)))
            times.append(time.perf_counter() - t0)
    ms = np.asarray(times) * 1e3
    h, w = images[0].shape[:2]
    return {"recording": str(path), "images": len(images), "width": int(w), "height": int(h),
            "median_ms": round(float(np.median(ms)), 2),
            "p99_ms": round(float(np.percentile(ms, 99)), 2),
            "tags_mean": round(float(np.mean(tags)), 2)}


def write_synthetic_recording(path: Path, hand: Any, obj: Any, fx: GraspFixture,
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
        w.write("graspstate/scene/init", scene_for(hand, obj, X0, stream[0].stamp_ns))
        for k, js in enumerate(stream):
            w.write("graspstate/hand/joint_state", js)
            if k % every == 0:
                w.write("graspstate/sim/ground_truth", GroundTruth(
                    stamp_ns=js.stamp_ns, X_PO=_pose_msg(fx.X_PO),
                    q_true_rad=[float(v) for v in fx.q_rad], bias_rad=zeros))
    return path


def replay_speed(path: Path, mode: Mode = Mode.JOINTS_TORQUE, config: EkfConfig | None = None,
                 models: tuple[Any, Any] | None = None) -> dict[str, Any]:
    """Offline evaluation speed of ``mode`` on ``path``: recorded duration over wall time, for
    the estimator alone and for the whole pass (reading and decoding included). ``models``:
    (hand, object) instead of those the recording names."""
    t0 = time.perf_counter()
    res = evaluate_recording(path, (mode,), config, models=models)
    wall = time.perf_counter() - t0
    r = res.results[0]
    return {"recording": str(path), "mode": mode.value, "duration_s": round(res.duration_s, 3),
            "estimator_wall_s": round(r.wall_s, 3), "total_wall_s": round(wall, 3),
            "x_real_time_estimator": round(res.duration_s / max(r.wall_s, 1e-9), 1),
            "x_real_time_total": round(res.duration_s / max(wall, 1e-9), 1),
            "terminal_pos_err_mm": round(r.terminal_pos_err_mm, 2)}


def run_bench(hand: Any, obj: Any, steps: int, recording: Path | None = None,
              apriltag_recording: Path | None = None) -> dict[str, Any]:
    """Everything ``graspstate bench`` reports, as one JSON-ready dict. The AprilTag row times
    the camera images of ``apriltag_recording`` (default: the shipped ``ketchup.mcap``; no row
    when that does not exist)."""
    fx = grasp_like_state(hand, obj)
    out: dict[str, Any] = {"hand": hand.name, "nq": hand.nq, "object": obj.name,
                           "pieces": len(obj.pieces),
                           "fusion_step": time_fusion_steps(hand, obj, fx, steps)}
    if EkfConfig().iterations > 1:  # the default re-runs the contacts per IEKF iteration
        default = time_fusion_steps(hand, obj, fx, max(10, steps // 4), config=EkfConfig())
        out["fusion_step_default_config"] = {"iterations": default["iterations"],
                                             **default["step"]}
    if recording is None:
        shipped = sorted(SHIPPED_RECORDINGS.glob("*.mcap"))
        recording = shipped[0] if shipped else None
    if recording is not None:
        out["replay"] = replay_speed(recording)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = write_synthetic_recording(Path(tmp) / "synthetic.mcap", hand, obj, fx)
            out["replay"] = {**replay_speed(path, models=(hand, obj)),
                             "recording": "synthetic (5 s, 200 Hz)"}
    tag_recording = SHIPPED_RECORDINGS / "ketchup.mcap"
    if apriltag_recording is not None:
        tag_recording = apriltag_recording
    if tag_recording.exists():
        out["apriltag"] = time_apriltag_detection(tag_recording)
    out["targets"] = {"step_p99_us": 1000.0, "replay_x_real_time": 20.0, "apriltag_ms": 15.0}
    return out
