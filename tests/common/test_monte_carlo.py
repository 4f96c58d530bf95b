"""Monte Carlo evaluation (graspstate.common.monte_carlo) on hand-made recordings with known errors.

The recording: the parallel gripper holding a box that never moves, the stated initial estimate
equal to the true pose. The ``rigid`` baseline never updates, so each run's error is exactly the
drawn initial error ``d`` (with the sign flipped) at every stamp, and its covariance stays the
stated one: the scores, the NEES and their statistics are known in closed form.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import CHI2_6_95, ErrorSeries, ModeResult
from graspstate.common.grasp_synthesis import scene_init
from graspstate.common.messages import GroundTruth, JointState, Pose, SceneInit
from graspstate.common.monte_carlo import (
    draw_initial_poses,
    error_bands,
    is_diverged,
    monte_carlo,
    nees_band,
    summarize,
)
from graspstate.common.recording import RecordingWriter
from tests.common.grasp_scenes import BOX_HALF_M, write_box_object, write_parallel_gripper

SIGMA_POS_M = 0.01
SIGMA_ROT_RAD = math.radians(4.0)


def write_static_recording(folder: Path, duration_s: float = 0.5, rate_hz: float = 100.0) -> Path:
    """The box at rest in the closed gripper; initial estimate = truth; stated sigmas above."""
    urdf, box_dir = write_parallel_gripper(folder), write_box_object(folder)
    names = ["left_slide", "right_slide"]
    X_true = fr.pose(fr.so3_exp([0.0, 0.0, 0.3]), [0.0, 0.0, 0.0])
    path = folder / "static.mcap"
    with RecordingWriter(path) as w:
        w.write("graspstate/scene/init",
                scene_init(urdf, box_dir, names, X_true, sigma_pos_m=SIGMA_POS_M,
                           sigma_rot_rad=SIGMA_ROT_RAD, sigma_bias_rad=1e-4, scenario="static"))
        for k in range(round(duration_s * rate_hz) + 1):
            stamp = 10**9 + round(k * 1e9 / rate_hz)
            w.write("graspstate/hand/joint_state",
                    JointState(stamp_ns=stamp, seq=k, names=names,
                               q_rad=[BOX_HALF_M, BOX_HALF_M], tau_Nm=[-5.0, -5.0]))
            w.write("truth/graspstate/ground_truth",
                    GroundTruth(stamp_ns=stamp, seq=k, X_PO=Pose.from_matrix(X_true),
                                q_true_rad=[BOX_HALF_M, BOX_HALF_M], bias_rad=[0.0, 0.0]))
    return path


@pytest.fixture(scope="module")
def static_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_static_recording(tmp_path_factory.mktemp("mc"))


def _scene(path: Path) -> SceneInit:
    from graspstate.common.recording import read_scene_init

    return read_scene_init(path)


def test_draws_follow_the_stated_covariance(static_recording: Path) -> None:
    scene = _scene(static_recording)
    X0 = scene.X_PO_init.matrix()
    d = np.array([fr.local_delta(X0, X) for X in draw_initial_poses(scene, 4000, seed=5)])
    sigma = np.array([SIGMA_POS_M] * 3 + [SIGMA_ROT_RAD] * 3)
    assert np.all(np.abs(d.mean(axis=0)) / sigma < 4.0 / np.sqrt(len(d)))  # 4 standard errors
    assert np.allclose(d[:, :3].std(axis=0), SIGMA_POS_M, rtol=0.05)
    assert np.allclose(d[:, 3:].std(axis=0), SIGMA_ROT_RAD, rtol=0.05)
    # draw k depends on (seed, k) only
    again = draw_initial_poses(scene, 3, seed=5)
    assert all(np.array_equal(a, b) for a, b in zip(again, draw_initial_poses(scene, 3, 5),
                                                    strict=True))


def test_scores_of_a_filter_that_never_updates_are_the_drawn_errors(
        static_recording: Path) -> None:
    n = 12
    [res] = monte_carlo([static_recording], (Mode.RIGID,), n, seed=3, jobs=1)
    scene = _scene(static_recording)
    X0 = scene.X_PO_init.matrix()
    d = np.array([fr.local_delta(X0, X) for X in draw_initial_poses(scene, n, seed=3)])
    pos_mm = np.linalg.norm(d[:, :3], axis=1) * 1e3
    rot_deg = np.degrees(np.linalg.norm(d[:, 3:], axis=1))
    nees = (d[:, :3] ** 2).sum(axis=1) / SIGMA_POS_M**2 + (d[:, 3:] ** 2).sum(axis=1) \
        / SIGMA_ROT_RAD**2
    for run, p, r, e in zip(res.runs, pos_mm, rot_deg, nees, strict=True):
        [m] = run.results
        assert m.terminal_pos_err_mm == pytest.approx(p, rel=1e-9)
        assert m.initial_pos_err_mm == pytest.approx(p, rel=1e-9)
        assert m.terminal_rot_err_deg == pytest.approx(r, rel=1e-6)
        assert m.mean_nees == pytest.approx(e, rel=1e-6)
        assert m.coverage_95 == (1.0 if e <= CHI2_6_95 else 0.0)
    [s] = res.summaries
    assert s.mc_runs == n and s.mode == "rigid"
    assert s.median_pos_err_mm == pytest.approx(np.median(pos_mm))
    assert s.p95_pos_err_mm == pytest.approx(np.percentile(pos_mm, 95))
    assert s.median_rot_err_deg == pytest.approx(np.median(rot_deg), rel=1e-6)
    assert s.mean_nees == pytest.approx(nees.mean(), rel=1e-6)
    assert s.converged_share == 0.0  # nothing moves: no run ends closer than it started
    assert s.diverged == 0


def test_mean_nees_of_a_consistent_filter_is_inside_the_band(static_recording: Path) -> None:
    n = 40
    [res] = monte_carlo([static_recording], (Mode.RIGID,), n, seed=11, jobs=2)
    [s] = res.summaries
    lo, hi = s.nees_band
    assert (lo, hi) == nees_band(n)
    assert lo < 6.0 < hi
    assert lo <= s.mean_nees <= hi
    assert 0.8 <= s.coverage_95 <= 1.0


def test_worker_count_does_not_change_the_results(static_recording: Path) -> None:
    modes = (Mode.RIGID, Mode.JOINTS)
    one = monte_carlo([static_recording], modes, 4, seed=2, jobs=1)[0]
    two = monte_carlo([static_recording], modes, 4, seed=2, jobs=2)[0]
    strip = [[{k: v for k, v in r.to_json().items() if k != "wall_s"} for r in run.results]
             for run in one.runs]
    assert strip == [[{k: v for k, v in r.to_json().items() if k != "wall_s"}
                      for r in run.results] for run in two.runs]
    for run_one, run_two in zip(one.runs, two.runs, strict=True):  # the errors over time too
        for a, b in zip(run_one.results, run_two.results, strict=True):
            assert len(a.series) == 51
            for name in ("t_s", "pos_err_mm", "rot_err_deg"):
                np.testing.assert_array_equal(getattr(a.series, name), getattr(b.series, name))
    for b1, b2 in zip(one.bands(), two.bands(), strict=True):
        np.testing.assert_array_equal(b1.pos_median_mm, b2.pos_median_mm)
        np.testing.assert_array_equal(b1.rot_p95_deg, b2.rot_p95_deg)


def _result(pos0: float, pos1: float, rot0: float, rot1: float,
            tilt1: float | None = None) -> ModeResult:
    return ModeResult("joints", pos1, rot1, pos1, rot1, 10, 0.1, initial_pos_err_mm=pos0,
                      initial_rot_err_deg=rot0, mean_nees=6.0, coverage_95=0.95,
                      terminal_tilt_err_deg=rot1 if tilt1 is None else tilt1)


def test_converged_and_diverged_follow_their_definitions() -> None:
    runs = [_result(10.0, 5.0, 5.0, 2.0),    # closer in both: converged
            _result(10.0, 5.0, 5.0, 6.0),    # rotation worse: not converged
            _result(10.0, 41.0, 5.0, 2.0),   # > 2 x 10 + 20 mm: diverged
            _result(10.0, 39.0, 5.0, 31.0),  # > 30 deg: diverged
            _result(10.0, 9.0, 5.0, 80.0, 4.0)]  # rolled 80 deg about z_O, tilt 4 deg
    assert [is_diverged(r) for r in runs] == [False, False, True, True, True]
    assert [is_diverged(r, tilt=True) for r in runs] == [False, False, True, True, False]
    s = summarize(runs)
    assert s.converged_share == 0.2 and s.diverged == 3 and s.diverged_tilt == 2
    with pytest.raises(ValueError, match="no Monte Carlo runs"):
        summarize([])


def test_eval_cli_monte_carlo_json(static_recording: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "eval", str(static_recording),
                          "--modes", "rigid,joints", "--monte-carlo", "3", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    [rec] = report["recordings"]
    assert [r["mode"] for r in rec["results"]] == ["rigid", "joints"]
    keys = {"mc_runs", "median_pos_err_mm", "p95_pos_err_mm", "median_rot_err_deg",
            "p95_rot_err_deg", "converged_share", "diverged", "mean_nees", "nees_band",
            "coverage_95"}
    assert keys <= set(rec["results"][0])
    assert rec["results"][0]["mc_runs"] == 3
    bad = subprocess.run([sys.executable, "-m", "graspstate.cli", "eval", str(static_recording),
                          "--monte-carlo", "0"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--monte-carlo 0" in bad.stderr


def _series_result(t_s: np.ndarray, pos: np.ndarray, rot: np.ndarray,
                   mode: str = "joints") -> ModeResult:
    series = ErrorSeries(t_s.astype(np.float32), pos.astype(np.float32), rot.astype(np.float32))
    return ModeResult(mode, float(pos[-1]), float(rot[-1]), 0.0, 0.0, len(t_s), 0.0,
                      series=series)


def test_error_bands_of_hand_made_series_have_the_known_quantiles() -> None:
    """21 runs, run i erring i (1 + t) mm and 2 i deg: with numpy's linear quantiles the 5 %,
    50 % and 95 % of i = 0..20 are exactly 1, 10 and 19; the run order must not matter."""
    t = np.arange(0.0, 1.0, 0.01)
    order = np.random.default_rng(4).permutation(21)
    runs = [_series_result(t, i * (1 + t), np.full_like(t, 2.0 * i)) for i in order]
    b = error_bands(runs)
    assert b.mode == "joints" and b.runs == 21 and len(b.t_s) == 100
    np.testing.assert_allclose(b.t_s, t, rtol=1e-6)
    np.testing.assert_allclose(b.pos_p05_mm, 1 + t, rtol=1e-6)
    np.testing.assert_allclose(b.pos_median_mm, 10 * (1 + t), rtol=1e-6)
    np.testing.assert_allclose(b.pos_p95_mm, 19 * (1 + t), rtol=1e-6)
    np.testing.assert_allclose(b.rot_p05_deg, 2.0)
    np.testing.assert_allclose(b.rot_median_deg, 20.0)
    np.testing.assert_allclose(b.rot_p95_deg, 38.0)
    assert np.all(b.count == 21)
    # between the samples the linear interpolation: 4 runs 0, 1, 2, 10: median 1.5, p95 8.8
    four = error_bands([_series_result(t, np.full_like(t, v), np.full_like(t, v))
                        for v in (10.0, 0.0, 2.0, 1.0)])
    np.testing.assert_allclose(four.pos_median_mm, 1.5)
    np.testing.assert_allclose(four.rot_p95_deg, 8.8, rtol=1e-6)
    np.testing.assert_allclose(four.pos_p05_mm, 0.15, rtol=1e-6)


def test_error_bands_of_runs_on_different_stamps() -> None:
    """A run scored from a later stamp on counts only where it has samples."""
    t = np.arange(5) * 0.01
    runs = [_series_result(t, np.full(5, 1.0), np.full(5, 1.0)),
            _series_result(t, np.full(5, 3.0), np.full(5, 3.0)),
            _series_result(t[2:], np.full(3, 8.0), np.full(3, 8.0))]
    b = error_bands(runs)
    np.testing.assert_array_equal(b.count, [2, 2, 3, 3, 3])
    np.testing.assert_allclose(b.pos_median_mm, [2.0, 2.0, 3.0, 3.0, 3.0])
    np.testing.assert_allclose(b.rot_p95_deg[:2], 1.0 + 0.95 * 2.0)
    with pytest.raises(ValueError, match="no Monte Carlo runs"):
        error_bands([])
    with pytest.raises(ValueError, match="one mode"):
        error_bands([runs[0], _series_result(t, t, t, mode="rigid")])
    with pytest.raises(ValueError, match="no run has errors over time"):
        error_bands([ModeResult("rigid", 0.0, 0.0, 0.0, 0.0, 0, 0.0)])


def test_bands_of_a_filter_that_never_updates_are_quantiles_of_the_drawn_errors(
        static_recording: Path) -> None:
    """``rigid`` on the static box: every run's error is its drawn error at every stamp, so the
    bands are flat at numpy's quantiles of the drawn errors, on the 100 Hz ground-truth grid."""
    n = 9
    [res] = monte_carlo([static_recording], (Mode.RIGID,), n, seed=8, jobs=1)
    scene = _scene(static_recording)
    X0 = scene.X_PO_init.matrix()
    d = np.array([fr.local_delta(X0, X) for X in draw_initial_poses(scene, n, seed=8)])
    pos_mm = np.linalg.norm(d[:, :3], axis=1) * 1e3
    rot_deg = np.degrees(np.linalg.norm(d[:, 3:], axis=1))
    [b] = res.bands()
    assert b.runs == n and len(b.t_s) == 51
    np.testing.assert_allclose(b.t_s, np.arange(51) * 0.01, atol=1e-6)  # s since the start
    for got, want in ((b.pos_p05_mm, np.quantile(pos_mm, 0.05)),
                      (b.pos_median_mm, np.median(pos_mm)),
                      (b.pos_p95_mm, np.quantile(pos_mm, 0.95)),
                      (b.rot_p05_deg, np.quantile(rot_deg, 0.05)),
                      (b.rot_median_deg, np.median(rot_deg)),
                      (b.rot_p95_deg, np.quantile(rot_deg, 0.95))):
        np.testing.assert_allclose(got, want, rtol=1e-5)
    # and, run by run, a direct numpy quantile of the series gives the same bands
    stack = np.stack([run.results[0].series.pos_err_mm for run in res.runs])
    np.testing.assert_allclose(b.pos_p95_mm, np.quantile(stack, 0.95, axis=0), rtol=1e-6)
    # the series stay out of the JSON
    assert "series" not in res.runs[0].results[0].to_json()
    assert len(json.dumps(res.runs[0].results[0].to_json())) < 1000
