"""`graspstate demo` on a shipped recording: table, JSON and a report with plots."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

PEN = REPO / "recordings" / "pen.mcap"


@pytest.mark.slow
def test_demo_json_and_report(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "demo", "--recording", str(PEN),
                          "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    (rec,) = report["recordings"]
    assert rec["scenario"] == "pen"
    modes = {r["mode"]: r for r in rec["results"]}
    assert set(modes) == {"rigid", "joints", "joints+torque"}
    for r in modes.values():
        assert r["steps"] > 1000 and r["terminal_pos_err_mm"] >= 0.0
    assert Path(report["report"]).read_text().count("## pen") == 1
    for name in ("pen_errors.png", "pen_frame.png"):  # the error plot, the camera frame
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({name})" in Path(report["report"]).read_text()


def test_demo_bad_recording_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "demo", "--recording", str(bad),
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "bad.mcap" in out.stderr and "Traceback" not in out.stderr
