"""Offline evaluation (common/evaluation.py, ``graspstate eval``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.common import frames as fr
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import (
    Track,
    axis_errors,
    evaluate_recording,
    nearest_indices,
    score,
)
from graspstate.common.grasp_synthesis import scene_init
from graspstate.common.messages import GraspEstimate, GroundTruth, JointState, Pose
from graspstate.common.recording import RecordingReader, RecordingWriter
from tests.common.grasp_scenes import (
    BOX_HALF_M,
    write_box_object,
    write_parallel_gripper,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED_KETCHUP = REPO / "recordings" / "ketchup.mcap"  # shipped: its absence is a failure
RESULT_KEYS = {"mode", "terminal_pos_err_mm", "terminal_rot_err_deg", "rms_pos_err_mm",
               "rms_rot_err_deg", "steps", "wall_s"}
SYMMETRY_KEYS = {"terminal_tilt_err_deg", "rms_tilt_err_deg", "terminal_pos_err_axial_mm",
                 "terminal_pos_err_radial_mm"}
CONSISTENCY_KEYS = {"initial_pos_err_mm", "initial_rot_err_deg", "mean_nees", "coverage_95"}
VISION_KEYS = {"feature_sets", "features_gated"}


def write_gripper_recording(folder: Path, duration_s: float = 1.5, rate_hz: float = 200.0,
                            seed: int = 3) -> Path:
    """The box held by the parallel gripper while both fingers carry it 10 mm towards -y;
    initial estimate 8 mm too far +y (and 1 mm off in the unobservable x and z)."""
    rng = np.random.default_rng(seed)
    urdf, box_dir = write_parallel_gripper(folder), write_box_object(folder)
    names = ["left_slide", "right_slide"]
    X_init = fr.pose(np.eye(3), [0.001, 0.008, 0.001])
    path = folder / "gripper.mcap"
    t0 = 10**9
    with RecordingWriter(path) as w:
        w.write("graspstate/scene/init", scene_init(urdf, box_dir, names, X_init,
                                                    sigma_bias_rad=1e-4, scenario="gripper"))
        n = round(duration_s * rate_hz)
        for k in range(n + 1):
            stamp = t0 + round(k * 1e9 / rate_hz)
            s = -0.010 * min(1.0, k / (0.8 * n))  # the box's (and fingers') travel in y
            q_true = np.array([BOX_HALF_M + s, BOX_HALF_M - s])
            q = q_true + rng.normal(scale=2e-5, size=2)
            tau = -10.0 + rng.normal(scale=0.05, size=2)  # both squeeze at 10 N
            w.write("graspstate/hand/joint_state",
                    JointState(stamp_ns=stamp, seq=k, names=names, q_rad=q.tolist(),
                               tau_Nm=tau.tolist()))
            if k % 2 == 0:
                w.write("truth/graspstate/ground_truth", GroundTruth(
                    stamp_ns=stamp, seq=k // 2,
                    X_PO=Pose.from_matrix(fr.pose(np.eye(3), [0, s, 0])),
                    q_true_rad=q_true.tolist(), bias_rad=[0.0, 0.0]))
    return path


@pytest.fixture(scope="module")
def gripper_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_gripper_recording(tmp_path_factory.mktemp("rec"))


def test_nearest_indices_and_score() -> None:
    stamps = np.array([0, 10, 20, 30])
    np.testing.assert_array_equal(nearest_indices(stamps, np.array([-5, 4, 6, 26, 99])),
                                  [0, 0, 1, 3, 3])
    est, truth = Track(), Track()
    for k in range(4):
        est.append(10 * k, fr.pose(np.eye(3), [0.001 * k, 0, 0]))
        truth.append(10 * k + 1, fr.pose(fr.so3_exp([0, 0, np.radians(2.0)]), [0, 0, 0]))
    r = score("joints", est, truth, steps=4, wall_s=0.5)
    assert r.terminal_pos_err_mm == pytest.approx(3.0)
    assert r.terminal_rot_err_deg == pytest.approx(2.0)
    assert r.rms_pos_err_mm == pytest.approx(np.sqrt(np.mean(np.array([0, 1, 4, 9.0]))))
    assert score("rigid", Track(), truth, 0, 0.0).to_json()["terminal_pos_err_mm"] is None


def test_axis_errors_split_about_and_across_the_symmetry_axis() -> None:
    """A true pose tilted 30 deg; estimates off about and along its z_O, and across it."""
    R_true = fr.so3_exp([np.radians(30.0), 0.0, 0.0])
    X_true = fr.pose(R_true, [0.01, 0.02, 0.03])
    z, x = R_true[:, 2], R_true[:, 0]
    # 40 deg about the object's own z_O (a rotation on the right), 3 mm along z_O, 4 mm across
    X_spin = fr.pose(R_true @ fr.so3_exp([0.0, 0.0, np.radians(40.0)]),
                     X_true[:3, 3] + 0.003 * z + 0.004 * x)
    # 7 deg about x_O: a pure tilt of the axis; 2 mm against z_O
    X_tilt = fr.pose(R_true @ fr.so3_exp([np.radians(7.0), 0.0, 0.0]), X_true[:3, 3] - 0.002 * z)
    tilt, axial, radial = axis_errors(np.stack([X_true, X_true]), np.stack([X_spin, X_tilt]))
    np.testing.assert_allclose(np.degrees(tilt), [0.0, 7.0], atol=1e-9)
    np.testing.assert_allclose(axial, [0.003, 0.002], atol=1e-12)
    np.testing.assert_allclose(radial, [0.004, 0.0], atol=1e-12)
    est, truth = Track(), Track()
    truth.append(0, X_true)
    est.append(0, X_spin)
    r = score("joints", est, truth, steps=1, wall_s=0.0)
    assert r.terminal_rot_err_deg == pytest.approx(40.0) and r.terminal_tilt_err_deg < 1e-6
    assert r.terminal_pos_err_mm == pytest.approx(5.0)
    assert (r.terminal_pos_err_axial_mm, r.terminal_pos_err_radial_mm) == (
        pytest.approx(3.0), pytest.approx(4.0))
    assert r.to_json()["rms_tilt_err_deg"] == pytest.approx(0.0, abs=1e-4)


def test_eval_on_synthetic_recording_beats_rigid(gripper_recording: Path) -> None:
    res = evaluate_recording(gripper_recording)
    by = {r.mode: r for r in res.results}
    assert set(by) == {"rigid", "joints", "joints+torque"} and res.scenario == "gripper"
    rigid = by["rigid"]
    assert rigid.terminal_pos_err_mm == pytest.approx(np.sqrt(1 + 18**2 + 1), abs=0.3)
    for mode in ("joints", "joints+torque"):
        assert by[mode].terminal_pos_err_mm < 3.0, by[mode]
        assert by[mode].rms_pos_err_mm < 0.5 * rigid.rms_pos_err_mm
        assert by[mode].steps == 301
    assert res.duration_s == pytest.approx(1.5)


def test_eval_cli_json_and_record(gripper_recording: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval.mcap"
    assert main(["eval", str(gripper_recording), "--modes", "rigid,joints+torque", "--json",
                 "--record", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert list(doc) == ["recordings"] and len(doc["recordings"]) == 1
    rec = doc["recordings"][0]
    assert set(rec) == {"recording", "scenario", "results"}
    assert [r["mode"] for r in rec["results"]] == ["rigid", "joints+torque"]
    assert all(set(r) == RESULT_KEYS | SYMMETRY_KEYS | CONSISTENCY_KEYS | VISION_KEYS
               for r in rec["results"])
    counts = {c.key: c.count for c in RecordingReader(out).channels()}
    assert counts == {"graspstate/eval/rigid/estimate": 301,
                      "graspstate/eval/joints+torque/estimate": 301,
                      "truth/graspstate/ground_truth": 151}
    first = next(RecordingReader(out).messages(keys=["eval/joints+torque/estimate"]))
    assert isinstance(first.message, GraspEstimate)
    assert first.stamp_ns == 10**9 and first.message.contacts  # contacts recorded
    # Human table, first 0.5 s only.
    assert main(["eval", str(gripper_recording), "--duration", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "Position in [mm]" in text and "joints+torque" in text and "x real time" in text
    assert "Tilt of z_O [deg]" in text and "Position across z_O [mm]" in text


def test_eval_cli_errors_exit_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"hello")
    for args in (["eval", str(tmp_path / "missing.mcap")], ["eval", str(bad)],
                 ["eval", str(bad), "--modes", "joints+torque+apriltag"]):
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("graspstate eval:") and "\n" not in err


@pytest.mark.slow
def test_torque_beats_rigid_on_shipped_ketchup() -> None:
    if not SHIPPED_KETCHUP.is_file():
        pytest.fail(f"shipped recording missing: {SHIPPED_KETCHUP}")
    res = evaluate_recording(SHIPPED_KETCHUP, (Mode.RIGID, Mode.JOINTS_TORQUE), duration_s=8.0)
    by = {r.mode: r for r in res.results}
    assert by["joints+torque"].terminal_pos_err_mm < by["rigid"].terminal_pos_err_mm



def test_scores_are_the_same_with_and_without_estimate_messages() -> None:
    """Without a sink the evaluation steps the filters without building GraspEstimates
    (GraspEKF.advance); the scores must be those of the messages' path, to the bit."""
    kept: list[GraspEstimate] = []
    quiet = evaluate_recording(SHIPPED_KETCHUP, (Mode.JOINTS, Mode.JOINTS_TORQUE),
                               duration_s=4.0)
    loud = evaluate_recording(SHIPPED_KETCHUP, (Mode.JOINTS, Mode.JOINTS_TORQUE),
                              duration_s=4.0, sink=lambda mode, est: kept.append(est))
    assert len(kept) == sum(r.steps for r in loud.results)
    for a, b in zip(quiet.results, loud.results, strict=True):
        assert (a.terminal_pos_err_mm, a.terminal_rot_err_deg, a.mean_nees, a.rms_pos_err_mm) \
            == (b.terminal_pos_err_mm, b.terminal_rot_err_deg, b.mean_nees, b.rms_pos_err_mm)
        np.testing.assert_array_equal(a.series.pos_err_mm, b.series.pos_err_mm)


def test_camera_modes_count_the_feature_sets_they_fuse() -> None:
    """Water, first 3 s: the AprilTag modes fuse the tag's sets (10 Hz images, handed over
    40 ms late), the joint modes none; vision-pnp solves each."""
    from pathlib import Path

    from graspstate.common.estimation.estimator import Mode
    from graspstate.common.evaluation import evaluate_recording

    water = Path(__file__).resolve().parents[2] / "recordings" / "water.mcap"
    res = evaluate_recording(water, (Mode.JOINTS_TORQUE, Mode.JOINTS_TORQUE_APRILTAG,
                                     Mode.VISION_PNP), duration_s=3.0)
    sets = {r.mode: r.feature_sets for r in res.results}
    assert sets["joints+torque"] == 0
    assert 25 <= sets["joints+torque+apriltag"] <= 31 and 25 <= sets["vision-pnp"] <= 31
    assert res.results[1].to_json()["feature_sets"] == sets["joints+torque+apriltag"]
