"""`graspstate demo` on a shipped recording: table, JSON and a report with plots."""

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO
from tests.helpers import free_port

PEN = REPO / "recordings" / "pen.mcap"


def _demo(tmp_path: Path, recording: Path, *extra: str) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "demo", "--recording",
                          str(recording), "--out", str(tmp_path), "--json",
                          "--port", str(free_port()), *extra],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.slow
def test_demo_runs_the_pipeline_and_agrees_with_eval(tmp_path: Path) -> None:
    report = _demo(tmp_path, PEN, "--compare")
    (rec,) = report["recordings"]
    assert rec["scenario"] == "pen"
    modes = {r["mode"]: r for r in rec["results"]}
    assert set(modes) == {"rigid", "joints", "joints+torque", "joints+torque+apriltag"}
    for r in modes.values():
        assert r["steps"] > 1000 and r["terminal_pos_err_mm"] >= 0.0
    nodes = {n["id"]: n for n in report["pipeline"]["nodes"]}
    assert {"kinematics", "torque", "fusion-joints", "vision-apriltag"} <= set(nodes)
    for n in nodes.values():  # every stage its own live process, and each did work
        assert n["pid"] and n["restarts"] == 0 and n["received"] > 0, n
    assert nodes["kinematics"]["sent"] == nodes["kinematics"]["received"]
    worst = report["comparison"]["max_abs_diff"]
    for mode in ("rigid", "joints", "joints+torque"):
        assert worst[mode]["pos_mm"] <= 1e-6 and worst[mode]["rot_deg"] <= 1e-6, worst
    # the pen has no tag: the camera mode is joints+torque with nothing more to fuse
    assert worst["joints+torque+apriltag"]["pos_mm"] <= 1e-6
    text = Path(report["report"]).read_text()
    assert text.count("## pen") == 1 and "| kinematics | kinematics |" in text
    for name in ("pen_errors.png", "pen_frame.png"):  # the error plot, the camera frame
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({name})" in text
    assert (tmp_path / "pen-pipeline.mcap").stat().st_size > 0  # the outputs, recorded


@pytest.mark.slow
def test_demo_camera_mode_agrees_with_eval_within_a_mm(tmp_path: Path) -> None:
    report = _demo(tmp_path, REPO / "recordings" / "ketchup.mcap", "--compare")
    worst = report["comparison"]["max_abs_diff"]
    assert worst["joints+torque"]["pos_mm"] <= 1e-6
    assert worst["joints+torque+apriltag"]["pos_mm"] <= 1.0
    assert worst["joints+torque+apriltag"]["rot_deg"] <= 0.5
    tag = {r["mode"]: r for r in report["recordings"][0]["results"]}["joints+torque+apriltag"]
    assert tag["terminal_pos_err_mm"] < 10.0  # the tags were fused: far better than rigid
    assert tag["feature_sets"] > 100  # counted by fusion, published in its estimates
    assert worst["joints+torque+apriltag"]["feature_sets"] <= 1  # a set after the last stamp


def test_demo_bad_recording_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "demo", "--recording", str(bad),
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "bad.mcap" in out.stderr and "Traceback" not in out.stderr
