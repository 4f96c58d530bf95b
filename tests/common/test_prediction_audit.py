"""The prediction audit: its scores, and Eq. 7 against the simulator on a shipped recording."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.common import frames as fr
from graspstate.common.prediction_audit import (
    MotionSums,
    audit_prediction,
    motion,
    pooled,
    pose_at,
)

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"


def test_scores_of_exact_missing_and_reversed_predictions() -> None:
    t = [np.array([1e-3, 0.0, 0.0]), np.array([0.0, 2e-3, 0.0])]
    exact, none, reversed_ = MotionSums(), MotionSums(), MotionSums()
    for v in t:
        exact.add(v, v)
        none.add(np.zeros(3), v)
        reversed_.add(-v, v)
    assert exact.scores() == {"intervals": 2, "cos": 1.0, "gain": 1.0, "residual": 0.0}
    assert none.scores()["residual"] == 1.0 and math.isnan(none.scores()["cos"])
    assert reversed_.scores()["cos"] == pytest.approx(-1.0)
    assert reversed_.scores()["residual"] == pytest.approx(4.0)


def test_motion_is_the_origin_shift_and_the_rotation_vector_in_P() -> None:
    c, s = math.cos(0.1), math.sin(0.1)
    X_a = np.eye(4)
    X_a[:3, 3] = [0.1, 0.0, 0.0]
    X_b = np.eye(4)
    X_b[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]  # 0.1 rad about z_P
    X_b[:3, 3] = [0.1, 0.002, 0.0]
    dp, dr = motion(X_a, X_b)
    np.testing.assert_allclose(dp, [0.0, 0.002, 0.0], atol=1e-15)
    np.testing.assert_allclose(dr, [0.0, 0.0, 0.1], atol=1e-12)


def test_truth_between_samples_is_interpolated_along_the_geodesic() -> None:
    c, s = math.cos(0.2), math.sin(0.2)
    X = np.tile(np.eye(4), (2, 1, 1))
    X[1, :3, :3] = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]  # 0.2 rad about x_P
    X[1, :3, 3] = [0.0, 0.0, 0.01]
    stamps = np.array([10_000_000, 20_000_000], dtype=np.int64)
    mid = pose_at(stamps, X, 17_500_000)
    assert mid is not None
    np.testing.assert_allclose(mid[:3, 3], [0.0, 0.0, 0.0075], atol=1e-15)
    np.testing.assert_allclose(fr.so3_log(mid[:3, :3]), [0.15, 0.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(pose_at(stamps, X, 20_000_000), X[1])  # a sample: itself
    assert pose_at(stamps, X, 20_000_001) is None and pose_at(stamps, X, 9_999_999) is None


def test_rigid_contacts_explain_the_brush_translation_with_the_simulators_contacts() -> None:
    audit = audit_prediction(RECORDINGS / "brush.mcap", mode="joints")
    sim = audit.sums["simulator"]
    # measured 0.94 / 0.13 (translation) and 0.87 / 0.27 (rotation) on 78 moving intervals
    assert sim["translation"].n >= 50
    assert sim["translation"].scores()["cos"] > 0.85
    assert sim["translation"].scores()["residual"] < 0.3
    assert sim["rotation"].scores()["cos"] > 0.7
    assert audit.sums["estimator"]["translation"].n > 10  # the estimator's own spans scored
    # the brush's spans: some driven and predicted, most without driving contacts (measured
    # 20 / 36 of 56)
    assert audit.spans["predicted"] > 5 and audit.spans["no_drive"] > audit.spans["predicted"]
    both = pooled([audit, audit])
    assert both.sums["model"]["rotation"].n == 2 * audit.sums["model"]["rotation"].n


def test_eval_prediction_audit_json_and_a_mode_without_contacts(capsys) -> None:
    path = str(RECORDINGS / "shampoo.mcap")
    assert main(["eval", path, "--prediction-audit", "--modes", "joints", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["prediction_audit"]
    assert [r["mode"] for r in rows] == ["joints"]
    assert set(rows[0]) >= {"simulator", "model", "estimator"}
    assert main(["eval", path, "--prediction-audit", "--modes", "rigid"]) == 2
    assert "joints or joints+torque" in capsys.readouterr().err
