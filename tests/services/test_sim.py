"""The MuJoCo simulator of the five experiments: physics, driver output, camera conventions.

Most checks read the shipped recordings (``recordings/*.mcap``, made by ``make recordings``) to
save time; a few short fresh runs cover the code path itself (tags and camera conventions,
determinism, the CLI, rates). Everything is the real simulator: MuJoCo, OSMesa, JPEG, MCAP.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from graspstate.cli import main as cli_main
from graspstate.common import frames
from graspstate.common.evaluation import load_models
from graspstate.common.messages import (
    CameraInfo,
    GroundTruth,
    Image,
    JointState,
    Pose,
    RunTruth,
    SceneInit,
)
from graspstate.common.models.hand import DEFAULT_HAND_URDF
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingReader
from graspstate.common.vision import apriltag
from graspstate.services.sim import scenarios
from graspstate.services.sim.core import SimConfig
from graspstate.services.sim.driver import DriverConfig
from graspstate.services.sim.experiment_checks import check_experiment
from graspstate.services.sim.runner import run_to_recording
from graspstate.services.sim.tags import tag_image

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = REPO / "recordings"
pytestmark = pytest.mark.slow


@dataclass
class Run:
    """The messages of one recording, by type, in time order."""

    init: SceneInit
    joints: list[JointState]
    truth: list[GroundTruth]
    images: list[Image]
    infos: list[CameraInfo]
    run: RunTruth

    def t(self, msg) -> float:
        return (msg.stamp_ns - self.init.stamp_ns) * 1e-9

    def truth_between(self, t0: float, t1: float) -> list[GroundTruth]:
        return [g for g in self.truth if t0 <= self.t(g) <= t1]


def read_run(path: Path) -> Run:
    by_type: dict[type, list] = {SceneInit: [], JointState: [], GroundTruth: [], Image: [],
                                 CameraInfo: [], RunTruth: []}
    with RecordingReader(path) as reader:
        for m in reader.messages():
            by_type[type(m.message)].append(m.message)
    return Run(by_type[SceneInit][0], by_type[JointState], by_type[GroundTruth],
               by_type[Image], by_type[CameraInfo], by_type[RunTruth][0])


_RUNS: dict[str, Run] = {}


def shipped(name: str) -> Run:
    if name not in _RUNS:
        path = RECORDINGS / f"{name}.mcap"
        if not path.exists():
            pytest.fail(f"{path} is missing: run `make recordings`")
        _RUNS[name] = read_run(path)
    return _RUNS[name]


def rotation_deg(X_a: np.ndarray, X_b: np.ndarray) -> float:
    return float(np.degrees(frames.pose_error(X_a, X_b)[1]))


# ---------------------------------------------------------------------------------------------
# The experiments' physics (shipped recordings)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", scenarios.SCENARIO_NAMES)
def test_recording_is_complete_and_small(name: str) -> None:
    path = RECORDINGS / f"{name}.mcap"
    run = shipped(name)
    duration = run.t(run.truth[-1])
    assert 15.0 <= duration <= 30.0
    assert path.stat().st_size <= 10e6
    assert run.init.scenario == name and run.init.object_model == scenarios.get(name).object_name
    # The hand id resolves to the installed project hand, wherever the package lives.
    hand, obj = load_models(run.init)
    assert hand.urdf_path == DEFAULT_HAND_URDF and obj.name == run.init.object_model
    rate = (len(run.joints) - 1) / (run.t(run.joints[-1]) - run.t(run.joints[0]))
    assert rate == pytest.approx(200.0, rel=1e-3)
    assert len(run.images) == len(run.infos) == pytest.approx(10 * duration, abs=2)


@pytest.mark.parametrize("name", scenarios.SCENARIO_NAMES)
def test_object_held_and_touched_while_grasped(name: str) -> None:
    """Each recording is a valid run of its experiment (held, touched, lifted, and the
    experiment's own motion: tilt, turn, slide, reversals, contact links)."""
    sc, run = scenarios.get(name), shipped(name)
    problems = check_experiment(sc, run.truth, run.init.stamp_ns)
    assert not problems, "\n".join(problems)


def test_ketchup_starts_20mm_too_high() -> None:
    sc, run = scenarios.get("ketchup"), shipped("ketchup")
    X0 = run.truth[0].X_PO.matrix()
    dp_P = run.init.X_PO_init.matrix()[:3, 3] - X0[:3, 3]
    up_P = sc.X_WP[:3, :3].T @ np.array([0.0, 0.0, 0.020])
    np.testing.assert_allclose(dp_P, up_P, atol=1e-6)


def test_experiment_checks_reject_a_dropped_object() -> None:
    """check_experiment is not vacuous: the pen's truth with the object fallen away fails."""
    sc, run = scenarios.get("pen"), shipped("pen")
    dropped = []
    for g in run.truth:
        X = g.X_PO.matrix()
        if run.t(g) > sc.held_from_s + 1.0:
            X[:3, 3] += [0.0, 0.0, 0.1]
        dropped.append(GroundTruth(stamp_ns=g.stamp_ns, X_PO=Pose.from_matrix(X),
                                   q_true_rad=g.q_true_rad, bias_rad=g.bias_rad,
                                   contact_links=[]))
    assert check_experiment(sc, dropped, run.init.stamp_ns)


# ---------------------------------------------------------------------------------------------
# Driver output (shipped recordings)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["ketchup", "pen"])
def test_measured_joints_are_truth_plus_bias_plus_noise(name: str) -> None:
    # Realism paper: the encoders read the motor side of elastic joints (q + tau / k), with the
    # bias and white noise, quantised to the encoder step (RunTruth has k and the step).
    run = shipped(name)
    k, step = run.run.joint_stiffness_Nm_per_rad, run.run.encoder_step_rad
    assert k > 0.0 and step > 0.0
    truth = {g.stamp_ns: g for g in run.truth}
    pairs = [(np.array(j.q_rad), truth[j.stamp_ns]) for j in run.joints if j.stamp_ns in truth]
    assert len(pairs) > 1000
    resid = np.array([q - np.array(g.q_true_rad) - np.array(g.tau_true_Nm) / k
                      for q, g in pairs])
    bias = np.array(pairs[0][1].bias_rad)
    assert np.all(np.abs(bias) <= np.radians(3.0)) and np.ptp(bias) > np.radians(1.0)
    np.testing.assert_allclose(resid.mean(axis=0), bias, atol=np.radians(0.02))
    expected_std = np.hypot(np.radians(0.1), step / np.sqrt(12.0))
    np.testing.assert_allclose(resid.std(axis=0), expected_std, rtol=0.15)
    assert run.joints[0].names == run.init.joint_names
    assert all(j.tau_Nm is not None and len(j.tau_Nm) == len(j.names) for j in run.joints[:10])


def test_torques_respond_to_the_grasp() -> None:
    sc, run = scenarios.get("ketchup"), shipped("ketchup")
    tau = np.array([j.tau_Nm for j in run.joints])
    t = np.array([run.t(j) for j in run.joints])
    before = np.abs(tau[t < 0.9] - np.array(run.run.torque_offset_Nm)).max(axis=0)
    during = np.abs(tau[(t > sc.held_from_s) & (t < sc.held_from_s + 1.0)]).mean(axis=0)
    assert before.max() < 0.1  # noise (0.02 N m) and free finger motion only
    assert during.max() > 0.5  # fingers pressing at their torque limits


def _texture_turns(tag_id: int) -> int:
    """Quarter turns (counter-clockwise as displayed) from the printed tag (libapriltag's own
    image) to the simulator's texture: 0 when the texture is the printed tag. A detected corner
    i is then where the model's corner (i + turns) % 4 projects."""
    texture, printed = tag_image(tag_id, px_per_cell=1), apriltag.tag_image(tag_id)
    return next(k for k in range(4) if np.array_equal(np.rot90(printed, k), texture))


def _tag_detections(run: Run, obj: ObjectModel, every: int = 1) -> tuple[int, int, list[float]]:
    """(frames in which a tag faces the camera, of those frames the ones where a facing tag is
    detected, the corner error (px, median of the four corners) of every detection)."""
    truth = {g.stamp_ns: g for g in run.truth}
    infos = {c.stamp_ns: c for c in run.infos}
    facing_frames = found_frames = 0
    errors: list[float] = []
    with apriltag.AprilTagDetector() as detector:
        for img in run.images[::every]:
            gt, info = truth.get(img.stamp_ns), infos[img.stamp_ns]
            if gt is None:
                continue
            # The true camera pose: CameraInfo carries the calibrated one (off by X_err).
            X_PC = info.X_PC.matrix() @ frames.inverse(run.run.camera_pose_error.matrix())
            X_CO = frames.inverse(X_PC) @ gt.X_PO.matrix()
            K = np.array(info.K).reshape(3, 3)
            grey = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_GRAYSCALE)
            assert grey is not None
            seen = {d.tag_id: d.corners_px for d in detector.detect(grey)}
            facing = found = False
            for tag, X_OT_sim in zip(obj.tags, run.run.tag_X_OT, strict=True):
                # The simulated tag (the object differs from its model): the same square,
                # placed at X_OT_sim instead of the model's X_OT.
                X_OT = X_OT_sim.matrix()
                X_CT = X_CO @ X_OT
                to_tag = X_CT[:3, 3] / np.linalg.norm(X_CT[:3, 3])
                # Facing: the printed face (normal -z_T) within 60 deg of the line of sight.
                if -X_CT[:3, 2] @ -to_tag < np.cos(np.radians(60.0)):
                    continue
                facing = True
                if tag.tag_id not in seen:
                    continue
                found = True
                corners_T = frames.transform_points(frames.inverse(tag.X_OT), tag.corners_O)
                p_C = frames.transform_points(X_CT, corners_T)
                uv = (p_C @ K.T)[:, :2] / p_C[:, 2:]
                # libapriltag's order is the model's (corners_O) for the printed tag; a turned
                # texture turns it (test_tag_texture_is_not_turned checks there is none).
                uv = np.roll(uv, -_texture_turns(tag.tag_id), axis=0)
                # Median of the four: a fingertip next to one corner pulls that corner alone.
                errors.append(float(np.median(np.linalg.norm(seen[tag.tag_id] - uv, axis=1))))
            facing_frames += facing
            found_frames += found
    return facing_frames, found_frames, errors


@pytest.mark.parametrize("name", ["ketchup", "brush", "water", "shampoo"])
def test_tags_detected_where_they_project(name: str) -> None:
    run = shipped(name)
    facing, found, errors = _tag_detections(run, ObjectModel.load(run.init.object_model), 4)
    assert facing > 0
    assert found >= 0.5 * facing, f"{name}: tags found in {found} of {facing} frames"
    # libapriltag measures 0.26-0.37 px median, 0.49 px at most (cv2.aruco: 0.42-0.86, 1.34).
    assert np.median(errors) < 0.6 and max(errors) < 1.5, f"{name}: corner errors {errors}"


# ---------------------------------------------------------------------------------------------
# Fresh runs: camera conventions, determinism, CLI
# ---------------------------------------------------------------------------------------------

def test_tag_texture_is_the_printed_tag() -> None:
    img = tag_image(7, px_per_cell=10)
    assert img.shape == (100, 100)
    assert np.all(img[:10] == 255) and np.all(img[10:20, 10:90] == 0)  # quiet zone, border
    with apriltag.AprilTagDetector() as detector:
        dets = detector.detect(cv2.copyMakeBorder(img, 20, 20, 20, 20, cv2.BORDER_CONSTANT,
                                                  value=255))
    assert [d.tag_id for d in dets] == [7] and dets[0].hamming == 0


def test_tag_texture_is_not_turned() -> None:
    # The printed tag itself, not a turned copy: libapriltag's corner order relies on it.
    for tag_id in (0, 1, 7):
        assert _texture_turns(tag_id) == 0
        np.testing.assert_array_equal(tag_image(tag_id, px_per_cell=10),
                                      apriltag.tag_image(tag_id, px_per_cell=10))


def test_fresh_run_projects_tags_through_camera_info(tmp_path: Path) -> None:
    out = tmp_path / "k.mcap"
    run_to_recording("ketchup", out, SimConfig(duration_s=0.5, seed=3,
                                               driver=DriverConfig(camera_rate_hz=10.0)))
    run = read_run(out)
    facing, found, errors = _tag_detections(run, ObjectModel.load("ketchup"))
    assert facing == found == len(run.images) == 6
    assert max(errors) < 0.8  # 0.33 px measured with libapriltag


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with RecordingReader(path) as reader:
        return [(m.key, m.stamp_ns, m.data) for m in reader.messages(decode=False)]


def test_same_seed_same_recording(tmp_path: Path) -> None:
    paths = [tmp_path / f"{k}.mcap" for k in "abc"]
    for path, seed in zip(paths, (5, 5, 6), strict=True):
        run_to_recording("brush", path, SimConfig(duration_s=0.25, seed=seed,
                                                  driver=DriverConfig(camera_rate_hz=20.0)))
    a, b, c = (_messages(p) for p in paths)
    assert len(a) > 50 and a == b
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert a != c


def test_cli_writes_a_recording_at_1khz(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "pen.mcap"
    rc = cli_main(["sim", "pen", "--out", str(out), "--duration", "0.3", "--no-camera",
                   "--joint-rate", "1000", "--seed", "2", "--init-offset", "10,0,0,0,0,90"])
    assert rc == 0
    assert "[" in capsys.readouterr().err  # the progress bar
    run = read_run(out)
    assert not run.images and len(run.joints) == 301 and len(run.truth) == 31
    X_true, X_init = run.truth[0].X_PO.matrix(), run.init.X_PO_init.matrix()
    np.testing.assert_allclose(X_init[:3, 3] - X_true[:3, 3], [0.010, 0.0, 0.0], atol=1e-9)
    assert rotation_deg(X_true, X_init) == pytest.approx(90.0)
    assert run.init.sigma_pos_m == pytest.approx(0.02)
    assert run.init.sigma_rot_rad == pytest.approx(np.radians(5.0))


@pytest.mark.parametrize("args", [
    ["nosuch", "--out", "x.mcap"],
    ["pen", "--out", "x.mcap", "--joint-rate", "300"],
    ["pen", "--out", "x.mcap", "--duration", "-1"],
    ["pen", "--out", "x.mcap", "--init-offset", "1,2,3"],
    ["pen", "--out", "x.mcap", "--seed", "-4"],
    ["pen", "--out", "/no/such/folder/x.mcap"],
])
def test_cli_rejects_bad_arguments(args: list[str], tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    rc: int | str | None
    try:
        rc = cli_main(["sim", *args])
    except SystemExit as exc:  # argparse
        rc = exc.code
    assert rc == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
