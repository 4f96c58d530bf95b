"""`graspstate info R.mcap [--json]`: channels, counts, rates, span; exit 2 on bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from graspstate.cli import main
from graspstate.common import messages as m
from graspstate.common.recording import RecordingWriter

GRASPSTATE = Path(sys.executable).parent / "graspstate"
MS = 1_000_000
JS, EST = "graspstate/hand/joint_state", "graspstate/fusion/estimate"


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """2 s of joint states at 1 kHz and estimates at 100 Hz, starting at t = 5 s."""
    path = tmp_path / "r.mcap"
    with RecordingWriter(path, chunk_size=8192) as w:
        w.write("graspstate/scene/init", m.example(m.SceneInit, stamp_ns=5000 * MS))
        for i in range(2001):
            w.write(JS, m.example(m.JointState, stamp_ns=(5000 + i) * MS, seq=i))
            if i % 10 == 0:
                w.write(EST, m.example(m.GraspEstimate, stamp_ns=(5000 + i) * MS, seq=i))
    return path


def test_json_lists_every_channel(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(recording), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info) == {"path", "duration_s", "complete", "channels"}
    assert info["path"] == str(recording) and info["complete"] is True
    assert info["duration_s"] == pytest.approx(2.0)
    chans = {c["key"]: c for c in info["channels"]}
    assert set(chans) == {JS, EST, "graspstate/scene/init"}
    assert all(set(c) == {"key", "type", "count", "rate_hz", "first_ns", "last_ns"}
               for c in chans.values())
    js, est = chans[JS], chans[EST]
    assert (js["type"], js["count"], js["first_ns"], js["last_ns"]) == (
        "JointState", 2001, 5000 * MS, 7000 * MS)
    assert js["rate_hz"] == pytest.approx(1000.0) and est["rate_hz"] == pytest.approx(100.0)
    assert (est["type"], est["count"]) == ("GraspEstimate", 201)


def test_text_table(recording: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(recording)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"{recording}: 3 channels, 2203 messages, 2.000 s"
    js_line = next(line for line in out.splitlines() if JS in line).split()
    assert js_line == [JS, "JointState", "2001", "1000.0", "5.000000", "7.000000"]


def test_cut_recording_is_reported_incomplete(recording: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["info", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    info = json.loads(captured.out)
    assert info["complete"] is False and captured.err == ""
    count = sum(c["count"] for c in info["channels"])
    assert 0 < count < 2203
    assert main(["info", str(cut)]) == 0
    assert "incomplete" in capsys.readouterr().out


@pytest.mark.parametrize("content", [None, b"", b"hello, not an mcap\n"])
def test_missing_or_bad_file_is_one_line_and_exit_2(tmp_path: Path, content: bytes | None,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["info", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and str(path) in captured.err


def test_installed_command(recording: Path, tmp_path: Path) -> None:
    out = subprocess.run([str(GRASPSTATE), "info", str(recording), "--json"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert {c["key"]: c["count"] for c in json.loads(out.stdout)["channels"]}[JS] == 2001
    data = bytearray(recording.read_bytes()[:len(recording.read_bytes()) // 2])  # no summary
    data[300] ^= 0xFF  # inside the first chunk's compressed data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data)
    out = subprocess.run([str(GRASPSTATE), "info", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and out.stdout == ""
    assert len(out.stderr.splitlines()) == 1 and "bad.mcap" in out.stderr, out.stderr
