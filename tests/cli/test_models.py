"""`graspstate models` loads the hand and every object in pinocchio/coal and MuJoCo."""

import json
import subprocess
import sys

from graspstate.common.models.objects import OBJECT_NAMES


def test_models_json_lists_hand_and_all_objects() -> None:
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "models", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr + out.stdout
    report = json.loads(out.stdout)
    assert report["errors"] == []
    hand = report["hand"]
    assert len(hand["joints"]) == 16
    assert hand["convex_pieces"] >= len(hand["links"]) > 0
    names = [o["name"] for o in report["objects"]]
    assert names == list(OBJECT_NAMES)
    for o in report["objects"]:
        assert o["convex_pieces"] >= 1 and o["mujoco_geoms"] == o["convex_pieces"]
        assert (len(o["tags"]) == 0) == (o["name"] == "pen")
    shampoo = next(o for o in report["objects"] if o["name"] == "shampoo")
    assert shampoo["convex_pieces"] >= 10


def test_models_reports_a_bad_urdf(tmp_path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "models", "--hand", str(bad)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "hand:" in out.stdout
