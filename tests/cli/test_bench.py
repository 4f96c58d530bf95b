"""``graspstate bench``: the report's structure (times are reported, never asserted)."""

from __future__ import annotations

import json

import pytest

from graspstate.cli import main


def test_bench_reports_step_times_and_replay(capsys) -> None:
    assert main(["bench", "--steps", "20", "--json", "--object", "ketchup",
                 "--pipeline-seconds", "0"]) == 0
    doc = json.loads(capsys.readouterr().out)
    fs = doc["fusion_step"]
    for part in ("step", "contacts", "kinematics_jacobians", "torque", "ekf_linalg"):
        assert 0.0 < fs[part]["median_us"] <= fs[part]["p99_us"]
    # the synthetic grasp keeps contacts in the update (ketchup: ~1.2 per step since the torque
    # stage lets the penetrating links explain the torques first; 3-4 before)
    assert fs["steps"] == 20 and fs["contacts_used_mean"] >= 1
    assert doc["replay"]["x_real_time_total"] > 0.0 and doc["nq"] == 16
    # a 300 ms late AprilTag set re-runs 300 ms of joint states: 60 at 200 Hz, 300 at 1 kHz
    late, late_1k = doc["late_features"], doc["late_features_1khz"]
    assert late["joint_rate_hz"] == 200 and abs(late["replayed_mean"] - 60) <= 2
    assert late_1k["joint_rate_hz"] == 1000 and abs(late_1k["replayed_mean"] - 300) <= 2
    assert 0.0 < late_1k["median_ms"] <= late_1k["p99_ms"]


def test_bench_times_the_pipeline_over_zenoh(capsys) -> None:
    assert main(["bench", "--steps", "20", "--json", "--object", "ketchup",
                 "--pipeline-seconds", "1"]) == 0
    rows = json.loads(capsys.readouterr().out)["pipeline"]["rows"]
    assert [r["rate_hz"] for r in rows] == [200.0, 1000.0]
    for r in rows:  # every joint state answered by an estimate, through three processes
        assert r["received"] == r["sent"] > 0 and r["fusion_steps"] > 0
        for prefix in ("latency", "final_latency", "fused_latency"):
            assert 0.0 < r[f"{prefix}_median_ms"] <= r[f"{prefix}_p99_ms"] <= r[f"{prefix}_max_ms"]
        # the first estimate of a stamp never comes after its final one
        assert r["latency_median_ms"] <= r["final_latency_median_ms"]


def test_a_faster_joint_rate_plays_the_recorded_motion_at_its_own_speed() -> None:
    from graspstate.cli.bench_pipeline import resampled
    from graspstate.common.messages import JointState

    names = ["a", "b"]
    recorded = [JointState(stamp_ns=7_000_000 + k * 5_000_000, names=names,
                           q_rad=[0.01 * k, -0.02 * k], tau_Nm=[0.1 * k, 0.0])
                for k in range(5)]  # 200 Hz, q and tau linear in time
    same = resampled(recorded, 200.0, 5, 10**12)
    assert [js.q_rad for js in same] == [js.q_rad for js in recorded]
    fast = resampled(recorded, 1000.0, 21, 10**12)
    assert [js.stamp_ns - 10**12 for js in fast] == [k * 1_000_000 for k in range(21)]
    # 1 ms apart at 1 kHz is a fifth of a recorded step, not a whole one (no fast-forward)
    assert fast[1].q_rad == pytest.approx([0.002, -0.004])
    assert fast[13].tau_Nm == pytest.approx([0.26, 0.0])
    assert fast[20].q_rad == pytest.approx(recorded[4].q_rad)  # the recording's last state
    with pytest.raises(ValueError, match="21 at 1000 Hz"):
        resampled(recorded, 1000.0, 25, 10**12)  # nothing beyond the recording
