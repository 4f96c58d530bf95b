"""Variants, realism knobs and truth of the simulator: the real MuJoCo scene and real recordings.

Checks that (1) ``--realism none`` simulates exactly the estimator's models, (2) each ``paper``
knob is present in the recording's RunTruth and acts on the messages as documented, (3) a
variant changes the true motion and is reproducible byte for byte, (4) the shipped recordings
are what today's simulator writes (first 0.5 s re-simulated), (5) the run sets are well formed.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import mujoco
import numpy as np
import pytest

from graspstate.cli import main as cli_main
from graspstate.common import frames
from graspstate.common import messages as m
from graspstate.common.models.hand import HandModel
from graspstate.common.recording import RecordingReader
from graspstate.services.sim import realism, scenarios
from graspstate.services.sim.core import SimConfig, Simulation
from graspstate.services.sim.run_sets import load_sets
from graspstate.services.sim.scene import Scene, build_scene
from graspstate.services.sim.variants import (
    CLOSING_SPEED_RANGE,
    apply_variant,
    draw_variant,
)

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _world_vertices(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> np.ndarray:
    g = model.geom(geom)
    mesh = int(model.geom_dataid[g.id])
    adr, n = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    v = model.mesh_vert[adr:adr + n]
    return v @ data.geom_xmat[g.id].reshape(3, 3).T + data.geom_xpos[g.id]


def _max_nearest(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of ``a`` to its nearest point of ``b`` (m)."""
    return float(np.max(np.min(np.linalg.norm(a[:, None] - b[None], axis=2), axis=1)))


def _scene(level: str, seed: int = 4) -> tuple[Scene, mujoco.MjData]:
    sc = scenarios.get("shampoo")
    rng = np.random.default_rng(seed)
    scene = build_scene(sc.scene_spec(SimConfig().hand_urdf), realism=realism.level(level),
                        realism_rng=rng, appearance_rng=rng)
    data = mujoco.MjData(scene.model)
    scene.reset(data)
    return scene, data


@pytest.mark.parametrize("level", ["none", "paper"])
def test_simulated_models_equal_the_estimators_only_without_realism(level: str) -> None:
    scene, data = _scene(level)
    draw = scene.realism
    # Object: every collision piece where the model (mapped by the draw) puts it.
    X_WO = scene.object_pose(data)
    worst_model = worst_draw = 0.0
    for k, piece in enumerate(scene.obj.pieces):
        sim = _world_vertices(scene.model, data, f"object_piece_{k}")
        model_W = frames.transform_points(X_WO, np.asarray(piece.vertices_O))
        drawn_W = frames.transform_points(X_WO, draw.deform(np.asarray(piece.vertices_O)))
        worst_model = max(worst_model, _max_nearest(sim, model_W))
        worst_draw = max(worst_draw, _max_nearest(sim, drawn_W))
    assert worst_draw < 1e-6
    # Hand: each joint's body at its URDF origin, lengthened by the drawn error.
    hand = scene.hand
    errors = []
    for i, name in enumerate(hand.joint_names):
        body = scene.model.joint(name).bodyid[0]
        pm = hand.pin_model
        urdf = pm.jointPlacements[pm.getJointId(name)].translation
        errors.append(np.linalg.norm(scene.model.body_pos[body]) - np.linalg.norm(urdf))
        assert errors[-1] == pytest.approx(draw.link_length_error_m[i], abs=1e-9)
    if level == "none":
        assert worst_model < 1e-6 and np.all(np.asarray(errors) == pytest.approx(0.0, abs=1e-12))
        assert np.all(draw.object_scale == 1.0) and draw.shape_amplitude_m == 0.0
    else:
        assert worst_model > 5e-4  # the shampoo the hand holds is not its model
        assert 0.0 < np.max(np.abs(errors)) <= 0.0005 + 1e-9


def _record_with_truth(tmp_path: Path, level: str, variant: int = 0, seed: int = 7,
                       duration_s: float = 0.6, name: str = "ketchup"
                       ) -> tuple[Path, Simulation, list[tuple[np.ndarray, m.CameraInfo]]]:
    """A short run whose true camera poses (X_PC at each CameraInfo) are noted from the
    simulator's state while it is written."""
    from graspstate.services.sim.runner import run_to_recording

    config = SimConfig(duration_s=duration_s, seed=seed, variant=variant, realism=level)
    sim = Simulation(scenarios.get(name), config)
    cams: list[tuple[np.ndarray, m.CameraInfo]] = []

    def observe(s: Simulation, key: str, msg: m.Message) -> None:
        if isinstance(msg, m.CameraInfo):
            X_WP = s.scene.palm_pose(s.data)
            cams.append((frames.inverse(X_WP) @ s.scene.camera_pose(s.data), msg))

    path = tmp_path / f"{name}_{level}_{variant}_{seed}.mcap"
    run_to_recording(name, path, config, observer=observe, simulation=sim)
    return path, sim, cams


def _read(path: Path) -> dict[type, list]:
    out: dict[type, list] = {}
    with RecordingReader(path) as reader:
        for r in reader.messages():
            out.setdefault(type(r.message), []).append(r.message)
    return out


def test_each_paper_knob_is_in_the_run_truth_and_acts(tmp_path: Path) -> None:
    path, _, cams = _record_with_truth(tmp_path, "paper")
    msgs = _read(path)
    (run,) = msgs[m.RunTruth]
    cfg = realism.LEVELS["paper"]
    # One value per knob, as drawn for this run.
    assert run.realism == "paper" and run.variant == 0 and run.seed == 7
    assert all(abs(s - 1.0) <= cfg.object_scale_max for s in run.object_scale)
    assert any(abs(s - 1.0) > 1e-4 for s in run.object_scale)
    assert 0.5e-3 < run.object_shape_rms_m < 4e-3
    assert 0.0 < max(map(abs, run.link_length_error_m)) <= cfg.link_length_max_m
    assert run.joint_stiffness_Nm_per_rad == cfg.joint_stiffness_Nm_per_rad
    assert run.encoder_step_rad == pytest.approx(2 * np.pi / 4096)
    assert 0.0 < max(map(abs, run.torque_offset_Nm)) < 5 * cfg.torque_offset_sigma_Nm
    X_err = run.camera_pose_error.matrix()
    dp_mm = np.linalg.norm(X_err[:3, 3]) * 1e3
    dr_deg = np.degrees(np.linalg.norm(frames.so3_log(X_err[:3, :3])))
    assert 0.0 < dp_mm < 10.0 and 0.0 < dr_deg < 1.5
    assert run.exposure_gain_wave[0] == cfg.exposure_amplitude and run.pixel_noise == 2.0
    assert run.jpeg_quality == 80
    appearance = json.loads(run.appearance_json)
    assert {"object_print", "table_texture", "distractor"} <= set(appearance)
    # The knobs act: encoder readings on the quantisation grid, offset by tau / k.
    js, gt = msgs[m.JointState], msgs[m.GroundTruth]
    step = run.encoder_step_rad
    q = np.array([j.q_rad for j in js])
    np.testing.assert_allclose(q / step, np.round(q / step), atol=1e-6)
    by_stamp = {g.stamp_ns: g for g in gt}
    pairs = [(j, by_stamp[j.stamp_ns]) for j in js if j.stamp_ns in by_stamp]
    resid = np.array([np.array(j.q_rad) - g.q_true_rad - np.array(g.bias_rad) for j, g in pairs])
    tau_true = np.array([g.tau_true_Nm for _, g in pairs])
    elastic = tau_true / run.joint_stiffness_Nm_per_rad
    # Torque sensors: the true torque, the run's offset, white noise of the stated size.
    tau_err = np.array([j.tau_Nm for j, _ in pairs]) - tau_true - np.array(run.torque_offset_Nm)
    assert np.std(tau_err) == pytest.approx(run.torque_noise_Nm, rel=0.1)
    assert abs(np.mean(tau_err)) < 0.1 * run.torque_noise_Nm
    # What is left is encoder noise (0.1 deg) and quantisation (0.088 deg / sqrt(12)).
    left = resid - elastic
    assert np.std(left) < np.radians(0.16) and np.std(elastic) > 0.0
    # Camera info reports the true camera pose times the calibration error.
    for X_PC_true, info in cams:
        np.testing.assert_allclose(info.X_PC.matrix(), X_PC_true @ X_err, atol=1e-9)


def test_realism_none_has_ideal_sensors(tmp_path: Path) -> None:
    path, _, cams = _record_with_truth(tmp_path, "none", duration_s=0.3)
    msgs = _read(path)
    (run,) = msgs[m.RunTruth]
    assert run.realism == "none" and run.object_scale == [1.0, 1.0, 1.0]
    assert run.object_shape_rms_m == 0.0 and not any(run.link_length_error_m)
    assert run.encoder_step_rad == 0.0 and run.joint_stiffness_Nm_per_rad == 0.0
    assert not any(run.torque_offset_Nm) and run.exposure_gain_wave[0] == 0.0
    assert json.loads(run.appearance_json) == {}
    for X_PC_true, info in cams:
        np.testing.assert_allclose(info.X_PC.matrix(), X_PC_true, atol=1e-12)


def test_one_knob_levels_switch_on_that_knob_only() -> None:
    only = realism.level("paper:elastic_joints")
    assert only.joint_stiffness_Nm_per_rad == 60.0
    none = realism.LEVELS["none"]
    for f in ("object_scale_max", "encoder_bits", "camera_pos_sigma_m", "object_print"):
        assert getattr(only, f) == getattr(none, f)
    with pytest.raises(ValueError, match="unknown realism level 'rough'"):
        realism.level("rough")
    with pytest.raises(ValueError, match="unknown realism knob"):
        realism.level("paper:wobble")


def test_variant_draws_stay_in_their_ranges_and_warp_the_phases() -> None:
    names = [f"j{i}" for i in range(16)]
    assert draw_variant(0, names).closing_speed_factor == 1.0
    draws = [draw_variant(k, names) for k in range(1, 60)]
    assert all(CLOSING_SPEED_RANGE[0] <= d.closing_speed_factor <= CLOSING_SPEED_RANGE[1]
               for d in draws)
    assert all(np.hypot(*d.placement_dxy_m) <= np.hypot(0.01, 0.01) for d in draws)
    assert all(abs(d.placement_yaw_rad) <= np.radians(15.0) for d in draws)
    assert all(max(map(abs, d.posture_offset_rad.values())) <= np.radians(3.0) for d in draws)
    assert len({d.closing_speed_factor for d in draws}) == len(draws)
    assert draw_variant(5, names) == draw_variant(5, names)
    with pytest.raises(ValueError, match="variant"):
        draw_variant(-1, names)
    base = scenarios.get("brush")
    hand_names = list(HandModel.from_urdf(SimConfig().hand_urdf).joint_names)
    for k in (1, 2, 3):
        v = apply_variant(base, draw_variant(k, hand_names))
        times = [kf.t_s for kf in v.keyframes]
        assert times == sorted(times)
        # Phases move with the keyframes that define them.
        k_held = [kf.t_s for kf in base.keyframes].index(base.held_from_s)
        assert v.held_from_s == pytest.approx(v.keyframes[k_held].t_s)
        assert v.duration_s >= v.keyframes[-1].t_s - 1e-9


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with RecordingReader(path) as reader:
        return [(r.key, r.stamp_ns, r.data) for r in reader.messages(decode=False)]


def test_a_variant_changes_the_motion_and_repeats_byte_for_byte(tmp_path: Path) -> None:
    from graspstate.services.sim.runner import run_to_recording

    paths = {}
    for tag, variant, seed in (("v0", 0, 7), ("v3", 3, 7), ("v3b", 3, 7), ("v3s", 3, 8)):
        paths[tag] = tmp_path / f"{tag}.mcap"
        run_to_recording("pen", paths[tag], SimConfig(duration_s=1.5, seed=seed, variant=variant,
                                                      camera=False))
    assert paths["v3"].read_bytes() == paths["v3b"].read_bytes()
    truth = {t: [g.X_PO.matrix() for g in _read(p)[m.GroundTruth]] for t, p in paths.items()}
    moved_mm = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) * 1e3
                   for a, b in zip(truth["v0"], truth["v3"], strict=True))
    assert moved_mm > 1.0  # a different true motion
    # Another seed: other sensor noise and realism draws on the same variant.
    js = {t: [j.q_rad for j in _read(p)[m.JointState]] for t, p in paths.items()}
    assert js["v3"] != js["v3s"]


@pytest.mark.parametrize("name", scenarios.SCENARIO_NAMES)
def test_shipped_recording_is_what_the_simulator_writes(name: str) -> None:
    from graspstate.services.sim.make_recordings import SEEDS, SHIPPED_REALISM

    shipped = REPO / "recordings" / f"{name}.mcap"
    with RecordingReader(shipped) as reader:
        first = next(iter(reader.messages())).stamp_ns
        expected = [(r.key, r.stamp_ns, r.data)
                    for r in reader.messages(end_ns=first + 500_000_000, decode=False)]
    sim = Simulation(scenarios.get(name), SimConfig(duration_s=0.5, seed=SEEDS[name],
                                                    realism=SHIPPED_REALISM))
    fresh = [(k, msg.stamp_ns, m.encode(msg)) for k, msg in sim.messages()]
    fresh = [t for t in fresh if t[1] <= first + 500_000_000]
    assert [(k, t) for k, t, _ in fresh] == [(k, t) for k, t, _ in expected]
    # Bit for bit on the machine that wrote them; another CPU's BLAS kernels change the last
    # digits of poses computed from MuJoCo's state (seen: 1e-14 px), so floats are compared to
    # 1e-9 relative. Integers, strings and image bytes must match exactly.
    # The files may have been written under an older schema version this build reads (the
    # version is the only field that differs then; messages.SCHEMA_VERSION).
    for (key, stamp, new), (_, _, old) in zip(fresh, expected, strict=True):
        if new != old:
            a, b = msgspec.msgpack.decode(new), msgspec.msgpack.decode(old)
            assert a["schema_version"] == m.SCHEMA_VERSION
            assert m.OLDEST_READ_SCHEMA_VERSION <= b["schema_version"] <= m.SCHEMA_VERSION
            b["schema_version"] = a["schema_version"]
            _assert_close(a, b, key, stamp)


def _assert_close(a: object, b: object, key: str, stamp: int, path: str = "") -> None:
    where = f"{key} @ {stamp}{path}"
    if isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, int | float) and isinstance(b, int | float), where
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12), (where, a, b)
    elif isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_close(a[k], b[k], key, stamp, f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, key, stamp, f"{path}[{i}]")
    elif isinstance(a, str) and isinstance(b, str) and a != b and a[:1] in "{[":
        _assert_close(json.loads(a), json.loads(b), key, stamp, path)  # RunTruth's JSON fields
    else:
        assert a == b, (where, a, b)


def test_run_sets_are_disjoint_and_checked(tmp_path: Path) -> None:
    sets = load_sets(REPO / "recordings" / "sets.yaml")
    assert {"tuning", "reporting"} <= set(sets)
    tuned = {r.variant for r in sets["tuning"].runs}
    reported = {r.variant for r in sets["reporting"].runs}
    assert tuned and reported and not tuned & reported and 0 not in reported
    bad = tmp_path / "sets.yaml"
    bad.write_text("tuning: {realism: paper, runs: [{variant: 1, seed: 1}]}\n"
                   "reporting: {realism: paper, runs: [{variant: 1, seed: 2}]}\n")
    with pytest.raises(ValueError, match="variant 1 is in both"):
        load_sets(bad)
    bad.write_text("tuning: {realism: paper, runs: [{variant: -1, seed: 1}]}\n")
    with pytest.raises(ValueError, match="set `tuning`, run 0"):
        load_sets(bad)
    bad.write_text("tuning: {realism: glossy, runs: []}\n")
    with pytest.raises(ValueError, match="glossy"):
        load_sets(bad)


def test_cli_checks_the_experiment(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "ketchup.mcap"
    assert cli_main(["sim", "ketchup", "--out", str(out), "--no-camera", "--seed", "9"]) == 0
    assert "a valid experiment" in capsys.readouterr().out
    assert cli_main(["sim", "ketchup", "--out", str(out), "--realism", "rough"]) == 2
    assert "unknown realism level 'rough'" in capsys.readouterr().err


def test_a_slip_event_moves_the_held_object_20mm(tmp_path: Path) -> None:
    from graspstate.services.sim.events import SlipEvent
    from graspstate.services.sim.runner import run_to_recording

    sc = scenarios.get("brush")
    t_slip = sc.lift_from_s + 3.0
    path = tmp_path / "slip.mcap"
    run_to_recording("brush", path, SimConfig(duration_s=t_slip + 1.0, seed=2, camera=False,
                                              slip=SlipEvent(t_s=t_slip)))
    msgs = _read(path)
    (run,) = msgs[m.RunTruth]
    assert json.loads(run.events_json)[0]["kind"] == "slip"
    t0 = msgs[m.SceneInit][0].stamp_ns
    track = [((g.stamp_ns - t0) * 1e-9, g.X_PO.matrix()[:3, 3]) for g in msgs[m.GroundTruth]]
    before = next(p for t, p in reversed(track) if t < t_slip)
    steady = [p for t, p in track if t_slip - 1.0 < t < t_slip]
    assert max(np.linalg.norm(p - before) for p in steady) < 1e-3  # held still before
    after = [np.linalg.norm(p - before) for t, p in track if t_slip + 0.5 <= t <= t_slip + 0.6]
    assert all(0.018 <= a <= 0.026 for a in after), after


@pytest.mark.slow
def test_a_slip_against_the_fingers_turns_the_health_degraded(tmp_path: Path) -> None:
    """The ketchup of tuning variant 1 slipping about 28 mm at 12 s (a run the health's change
    test was chosen on; docs/results.md, Health and slip): `degraded` within 0.5 s, never before
    the slip, never `lost`."""
    from graspstate.common.evaluation import Mode, evaluate_recording
    from graspstate.services.sim.events import SlipEvent
    from graspstate.services.sim.runner import run_to_recording

    t_slip = 12.0
    path = tmp_path / "slip.mcap"
    run_to_recording("ketchup", path, SimConfig(duration_s=t_slip + 1.0, seed=101, variant=1,
                                                camera=False, slip=SlipEvent(t_s=t_slip)))
    msgs = _read(path)
    t0 = msgs[m.SceneInit][0].stamp_ns
    track = [((g.stamp_ns - t0) * 1e-9, g.X_PO.matrix()[:3, 3]) for g in msgs[m.GroundTruth]]
    before = next(p for t, p in reversed(track) if t < t_slip)
    assert np.linalg.norm(track[-1][1] - before) > 0.018  # it did slip
    health: list[tuple[float, str]] = []
    evaluate_recording(path, [Mode.JOINTS_TORQUE],
                       sink=lambda _, est: health.append(((est.stamp_ns - t0) * 1e-9, est.health)))
    assert all(h == "ok" for t, h in health if t < t_slip)
    assert any(h == "degraded" for t, h in health if t_slip <= t < t_slip + 0.5)
    assert all(h != "lost" for _, h in health)
