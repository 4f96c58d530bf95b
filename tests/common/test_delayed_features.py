"""Feature sets fused at their capture stamp by rollback (GraspEKF.fuse_features), on a shipped
recording with its real camera images and the real libapriltag."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import load_models
from graspstate.common.messages import GroundTruth, JointState
from graspstate.common.recording import RecordingReader, read_scene_init
from graspstate.common.vision.recorded_features import TimedFeatureSet, tag_feature_sets

KETCHUP = Path(__file__).resolve().parents[2] / "recordings" / "ketchup.mcap"
SECONDS = 6.0
MS = 1_000_000


def load(path: Path, seconds: float) -> dict:
    """The first ``seconds`` of ``path``: models, joint states, feature sets (0 latency), truth."""
    scene = read_scene_init(path)
    hand, obj = load_models(scene)
    with RecordingReader(path) as reader:
        keys = [c.key for c in reader.channels()]
        js_key = next(k for k in keys if k.endswith("hand/joint_state"))
        gt_key = next(k for k in keys if k.endswith("ground_truth"))
        joints, truth = [], {}
        for rec in reader.messages(keys=[js_key, gt_key]):
            if isinstance(rec.message, JointState):
                joints.append(rec.message)
            elif isinstance(rec.message, GroundTruth):
                truth[rec.message.stamp_ns] = rec.message.X_PO.matrix()
    end = joints[0].stamp_ns + round(seconds * 1e9)
    joints = [js for js in joints if js.stamp_ns <= end]
    sets = tag_feature_sets(path, obj, 0, end_ns=end).sets
    return {"scene": scene, "hand": hand, "obj": obj, "joints": joints, "sets": sets,
            "truth": truth[max(t for t in truth if t <= end)], "truth_track": truth}


@pytest.fixture(scope="module")
def recording() -> dict:
    rec = load(KETCHUP, SECONDS)
    assert len(rec["sets"]) > 40  # the tag is seen in nearly every image of the first 6 s
    return rec


def run(rec: dict, latency_ms: float, as_current: bool = False, flush: bool = True,
        config: EkfConfig | None = None, errors: list[tuple[float, float]] | None = None,
        ) -> GraspEKF:
    """Joint states in order; each set handed over ``latency_ms`` after its capture, after the
    joint state that passes that time; ``as_current``: restamped with the hand-over time, i.e.
    fused as if it had been taken then; ``flush``: the sets still due at the end, too;
    ``errors``: filled with the pose error (m, rad) at every joint state with truth."""
    f = GraspEKF(rec["hand"], rec["obj"], rec["scene"], Mode.JOINTS_TORQUE_APRILTAG, config,
                 contact_messages=False)
    pending: list[TimedFeatureSet] = list(rec["sets"])
    lat = round(latency_ms * MS)

    def hand_over(s: TimedFeatureSet, now_ns: int) -> None:
        fs = msgspec.structs.replace(s.features, stamp_ns=now_ns) if as_current else s.features
        f.fuse_features(s.camera, fs)

    for js in rec["joints"]:
        f.advance(js)
        while pending and pending[0].features.stamp_ns + lat <= js.stamp_ns:
            hand_over(pending.pop(0), js.stamp_ns)
        if errors is not None and js.stamp_ns in rec["truth_track"] and f.state is not None:
            errors.append(fr.pose_error(rec["truth_track"][js.stamp_ns], f.state.X_PO))
    if flush:
        for s in pending:
            hand_over(s, rec["joints"][-1].stamp_ns)
    return f


def _error(rec: dict, f: GraspEKF) -> tuple[float, float]:
    assert f.state is not None
    return fr.pose_error(rec["truth"], f.state.X_PO)


@pytest.mark.slow
def test_late_features_give_the_on_time_estimate(recording: dict) -> None:
    on_time = run(recording, 0.0)
    late = run(recording, 300.0)
    assert on_time.stats.late_sets == 0 and late.stats.late_sets == len(recording["sets"]) - 1
    assert late.stats.replayed_steps > 50 * late.stats.late_sets
    assert on_time.stats.feature_sets == late.stats.feature_sets > 40
    a, b = on_time.state, late.state
    assert a is not None and b is not None
    d = fr.local_delta(a.X_PO, b.X_PO)
    assert np.linalg.norm(d[:3]) < 1e-6 and np.linalg.norm(d[3:]) < 1e-6
    assert np.allclose(a.P, b.P, rtol=1e-6, atol=1e-15)
    assert np.allclose(a.bias_rad, b.bias_rad, atol=1e-9)


def test_too_old_dropped_and_future_rejected(recording: dict) -> None:
    f = run(recording, 0.0, flush=False, config=EkfConfig(history_s=0.5))
    first, last = recording["sets"][0], recording["joints"][-1].stamp_ns
    out = f.fuse_features(first.camera, first.features)  # 6 s old, history 0.5 s
    assert out.status == "too_old" and f.stats.features_too_old == 1
    future = msgspec.structs.replace(first.features, stamp_ns=last + 200 * MS)
    state = f.state
    out = f.fuse_features(first.camera, future)
    assert out.status == "future" and f.stats.features_future == 1 and f.state is state
    # a mode without vision leaves feature sets alone
    g = GraspEKF(recording["hand"], recording["obj"], recording["scene"], Mode.JOINTS_TORQUE)
    g.advance(recording["joints"][0])
    assert g.fuse_features(first.camera, first.features).status == "ignored"


# --- a synthetic grasp whose object moves in P during the latency ----------------------------
V_Y = 0.02  # m/s: both fingers carry the box along +y
LATENCY_MS = 300.0


def _carried_box(tmp_path: Path, latency_ms: float, as_current: bool,
                 config: EkfConfig | None = None) -> float:
    """|y error| (m) at the end of 1.5 s of the parallel gripper carrying a box along +y at
    V_Y, with exact box-corner features at 10 Hz handed over ``latency_ms`` late."""
    from graspstate.common.grasp_synthesis import scene_init
    from graspstate.common.messages import FeatureSet
    from graspstate.common.models.hand import HandModel
    from graspstate.common.models.objects import ObjectModel
    from graspstate.common.vision.camera import PinholeCamera, look_at
    from tests.common.grasp_scenes import BOX_HALF_M, write_box_object, write_parallel_gripper

    tmp_path.mkdir(parents=True, exist_ok=True)
    urdf, box_dir = write_parallel_gripper(tmp_path), write_box_object(tmp_path)
    names = ["left_slide", "right_slide"]
    scene = scene_init(urdf, box_dir, names, np.eye(4), sigma_bias_rad=1e-4)
    f = GraspEKF(HandModel.from_urdf(urdf), ObjectModel.load(box_dir), scene,
                 Mode.JOINTS_TORQUE_APRILTAG, config, contact_messages=False)
    K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
    cam = PinholeCamera("c", K, look_at(np.array([0.25, -0.1, 0.15]), np.zeros(3)), 640, 480)
    h = BOX_HALF_M
    corners = np.array([[sx * h, sy * h, sz * h] for sx in (-1, 1) for sy in (-1, 1)
                        for sz in (-1, 1)])
    pending: list[tuple[int, FeatureSet]] = []
    t0, lat = 1_000 * MS, round(latency_ms * MS)
    for k in range(301):  # 200 Hz, 1.5 s
        t = t0 + k * 5 * MS
        y = V_Y * k * 0.005
        f.advance(JointState(stamp_ns=t, names=names, q_rad=[h + 0.0005 + y, h + 0.0005 - y],
                             tau_Nm=[-10.0, -10.0]))
        if k % 20 == 0:  # 10 Hz images of the true box
            uv, _ = cam.project(fr.pose(np.eye(3), [0.0, y, 0.0]), corners)
            pending.append((t + lat, FeatureSet(
                stamp_ns=t, source="apriltag", pixels_px=uv.ravel().tolist(),
                points_O=corners.ravel().tolist(), sigma_px=1.0)))
        while pending and (pending[0][0] <= t or k == 300):  # all handed over at the end
            fs = pending.pop(0)[1]
            f.fuse_features(cam, msgspec.structs.replace(fs, stamp_ns=t) if as_current else fs)
    assert f.state is not None and f.stats.feature_sets >= 10
    return abs(float(f.state.X_PO[1, 3]) - V_Y * 1.5)


def test_moving_object_late_features_by_rollback_and_as_if_current(tmp_path: Path) -> None:
    # with the camera's calibration taken as exact: the stale pixels can only move the box
    exact = EkfConfig(sigma_camera_pos_m=0.0, sigma_camera_rot_rad=0.0, sigma_pixel_px=4.0)
    on_time = _carried_box(tmp_path / "a", 0.0, False, exact)
    rollback = _carried_box(tmp_path / "b", LATENCY_MS, False, exact)
    as_current = _carried_box(tmp_path / "c", LATENCY_MS, True, exact)
    assert abs(rollback - on_time) < 1e-6
    # stale pixels fused now pull the box back towards where it was 300 ms (6 mm) ago
    assert as_current > rollback + 0.5e-3, (on_time, rollback, as_current)
    # with the calibration estimated (the default) the rollback still equals on time; fused as
    # current, the lag goes partly into the camera's correction instead (docs: Delayed features)
    on_time = _carried_box(tmp_path / "d", 0.0, False)
    assert abs(_carried_box(tmp_path / "e", LATENCY_MS, False) - on_time) < 1e-6


def test_estimates_count_fused_and_gated_features(recording: dict) -> None:
    f = run(recording, 0.0, flush=False)
    est = f.step(msgspec.structs.replace(recording["joints"][-1],
                                         stamp_ns=recording["joints"][-1].stamp_ns + 5 * MS))
    assert est is not None
    # about ten images a second, four corners each, in the window of the last second
    assert 28 <= est.features_fused + est.features_gated <= 44
    assert est.features_gated <= f.stats.features_gated


def test_camera_random_walks_hold_within_their_window_of_a_fused_set(recording: dict) -> None:
    # one fusion step in 5 s: the steps below are predictions only, from the same joints (no
    # motion), so the orientation variance grows by the random walk alone
    cfg = EkfConfig(sigma_rot_rw_rad=0.1, sigma_rot_rw_camera_rad=0.02, camera_rw_window_s=0.5,
                    update_rate_hz=0.2)
    f = run(recording, 0.0, flush=False, config=cfg)
    last_set = max(s.features.stamp_ns for s in recording["sets"])
    assert f.config.sigma_rot_rw_rad == 0.1
    assert f.process_config(last_set + 500 * MS).sigma_rot_rw_rad == 0.02
    assert f.process_config(last_set + 501 * MS) is f.config
    st, js = f.state, recording["joints"][-1]
    assert st is not None and js.stamp_ns - last_set < 400 * MS

    def growth(stamp_ns: int) -> float:
        """Orientation variance added per second by a predicted step to ``stamp_ns``."""
        g = run(recording, 0.0, flush=False, config=cfg)
        g.advance(msgspec.structs.replace(js, stamp_ns=stamp_ns))
        assert g.state is not None and g.stats.fused == f.stats.fused
        return float(np.trace(g.state.P[3:6, 3:6]) - np.trace(st.P[3:6, 3:6])) / (
            (stamp_ns - js.stamp_ns) * 1e-9)

    assert growth(last_set + 400 * MS) == pytest.approx(3 * 0.02**2, rel=1e-6)
    assert growth(js.stamp_ns + 2000 * MS) == pytest.approx(3 * 0.1**2, rel=1e-6)
    # None: the joint modes' walks
    same = EkfConfig(sigma_pos_rw_camera_m=None, sigma_rot_rw_camera_rad=None)
    assert same.seen_by_camera() == same
