"""``graspstate eval --torque-audit`` on a shipped recording, and its error path."""

from __future__ import annotations

import json
from pathlib import Path

from graspstate.cli import main

REPO = Path(__file__).resolve().parents[2]


def test_torque_audit_counts_are_consistent(capsys) -> None:
    assert main(["eval", str(REPO / "recordings" / "brush.mcap"), "--torque-audit",
                 "--json"]) == 0
    [audit] = json.loads(capsys.readouterr().out)["torque_audit"]
    assert audit["scenario"] == "brush" and audit["samples"] > 1000
    assert audit["false_accepted"] + audit["true_gap_accepted"] == audit["accepted_gap"]
    assert audit["accepted_gap"] <= audit["gap_candidates"]
    # the brush's gap contacts at the true state are true ones (the tripod's soft pads)
    assert audit["true_gap_accepted"] > 0 and audit["false_share"] < 0.05


def test_torque_audit_of_a_missing_recording_is_one_line(capsys, tmp_path: Path) -> None:
    assert main(["eval", str(tmp_path / "none.mcap"), "--torque-audit"]) == 2
    err = capsys.readouterr().err.strip()
    assert "none.mcap" in err and "\n" not in err and "Traceback" not in err
