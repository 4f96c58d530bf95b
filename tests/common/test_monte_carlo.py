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
from graspstate.common.evaluation import CHI2_6_95, ModeResult
from graspstate.common.grasp_synthesis import scene_init
from graspstate.common.messages import GroundTruth, JointState, Pose, SceneInit
from graspstate.common.monte_carlo import (
    draw_initial_poses,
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
            w.write("graspstate/sim/ground_truth",
                    GroundTruth(stamp_ns=stamp, seq=k, X_PO=Pose.from_matrix(X_true),
                                q_true_rad=[BOX_HALF_M, BOX_HALF_M], bias_rad=[0.0, 0.0]))
    return path


@pytest.fixture(scope="module")
def static_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_static_recording(tmp_path_factory.mktemp("mc"))


def _scene(path: Path) -> SceneInit:
    from graspstate.common.monte_carlo import _scene_of

    return _scene_of(path)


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


def _result(pos0: float, pos1: float, rot0: float, rot1: float) -> ModeResult:
    return ModeResult("joints", pos1, rot1, pos1, rot1, 10, 0.1, initial_pos_err_mm=pos0,
                      initial_rot_err_deg=rot0, mean_nees=6.0, coverage_95=0.95)


def test_converged_and_diverged_follow_their_definitions() -> None:
    runs = [_result(10.0, 5.0, 5.0, 2.0),    # closer in both: converged
            _result(10.0, 5.0, 5.0, 6.0),    # rotation worse: not converged
            _result(10.0, 41.0, 5.0, 2.0),   # > 2 x 10 + 20 mm: diverged
            _result(10.0, 39.0, 5.0, 31.0)]  # > 30 deg: diverged
    assert [is_diverged(r) for r in runs] == [False, False, True, True]
    s = summarize(runs)
    assert s.converged_share == 0.25 and s.diverged == 2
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
