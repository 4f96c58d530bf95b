"""`graspstate models` loads the hand and every object in pinocchio/coal and MuJoCo;
`graspstate models add-object` adds a user's object from a mesh (real files, real coacd)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspstate.common.models.objects import OBJECT_NAMES, OBJECTS_DIR, read_obj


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


# --- graspstate models add-object ------------------------------------------------------------

def _cli(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    """``python -m graspstate.cli ARGS`` with the user data dir and the coacd cache in
    ``tmp_path`` (plain progress lines: not a terminal)."""
    env = {**os.environ, "GRASPSTATE_DATA": str(tmp_path / "data"),
           "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("GRASPSTATE_NO_PROGRESS", None)
    return subprocess.run([sys.executable, "-m", "graspstate.cli", *args], capture_output=True,
                          text=True, timeout=120, env=env)


FAST = ["--coacd", "resolution=500", "mcts_iterations=40", "mcts_nodes=10", "mcts_max_depth=2"]


def _ketchup_mm(tmp_path: Path, drop_top: bool = False) -> Path:
    """The shipped ketchup mesh in mm as STL; ``drop_top``: without the cap top's centre fan."""
    import trimesh

    v, f = read_obj(OBJECTS_DIR / "ketchup" / "mesh.obj")
    if drop_top:
        f = f[~np.any(f == int(np.argmax(v[:, 2])), axis=1)]
    path = tmp_path / ("holed.stl" if drop_top else "ketchup_mm.stl")
    trimesh.Trimesh(v * 1e3, f, process=False).export(path)
    return path


def test_add_object_writes_a_folder_the_models_command_loads(tmp_path: Path) -> None:
    mesh = _ketchup_mm(tmp_path)
    out = _cli(["models", "add-object", "bottle", "--mesh", str(mesh), "--scale", "0.001",
                "--json", *FAST], tmp_path)
    assert out.returncode == 0, out.stderr
    added = json.loads(out.stdout)
    folder = tmp_path / "data" / "objects" / "bottle"
    assert added["directory"] == str(folder) and (folder / "object.json").is_file()
    assert added["cache_hit"] is False and added["pieces"] >= 1
    assert added["extent_mm"] == pytest.approx([65.0, 51.0, 190.0], abs=0.6)
    steps = [line for line in out.stderr.splitlines() if line.startswith("add-object bottle: ")]
    assert [s.split()[2] for s in steps] == ["1/3", "2/3", "3/3"]  # check, decompose, write
    assert "checked:" in steps[0] and "convex piece" in steps[1] and "wrote" in steps[2]
    # by name, from the user data dir; in pinocchio/coal and MuJoCo
    listed = _cli(["models", "--object", "bottle", "--json"], tmp_path)
    assert listed.returncode == 0, listed.stderr + listed.stdout
    (obj,) = json.loads(listed.stdout)["objects"]
    assert obj["name"] == "bottle" and obj["convex_pieces"] == added["pieces"]
    assert obj["mujoco_geoms"] == obj["convex_pieces"]
    # again: refused without --force; with it, served from the cache; text summary
    again = _cli(["models", "add-object", "bottle", "--mesh", str(mesh), "--scale", "0.001",
                  *FAST], tmp_path)
    assert again.returncode == 2 and "exists; --force replaces it" in again.stderr
    forced = _cli(["models", "add-object", "bottle", "--mesh", str(mesh), "--scale", "0.001",
                   "--force", *FAST], tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert "from the cache" in forced.stdout and "use it: --object bottle" in forced.stdout


@pytest.mark.parametrize("problem", ["hole", "scale", "coacd", "format"])
def test_add_object_errors_exit_2_with_one_line(tmp_path: Path, problem: str) -> None:
    args = {"hole": ["--mesh", str(_ketchup_mm(tmp_path, drop_top=True)), "--scale", "0.001"],
            "scale": ["--mesh", str(_ketchup_mm(tmp_path))],
            "coacd": ["--mesh", str(_ketchup_mm(tmp_path)), "--coacd", "threshold"],
            "format": ["--mesh", str(tmp_path / "bottle.step")]}[problem]
    out = _cli(["models", "add-object", "bottle", *args], tmp_path)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and "Traceback" not in out.stderr, out.stderr
    expect = {"hole": r"mesh has a hole: boundary loop of \d+ edges around \(",
              "scale": r"implausible size: .* try --scale 0\.001 \(file in mm: 190 mm\)",
              "coacd": r"--coacd 'threshold': expected KEY=VALUE",
              "format": r"unsupported mesh format '\.step'"}[problem]
    assert re.search(expect, errors[0]), errors[0]
    assert not (tmp_path / "data" / "objects" / "bottle").exists()


def test_models_usage_without_an_action_is_unchanged(tmp_path: Path) -> None:
    out = _cli(["models", "--object", "pen", "--json"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert [o["name"] for o in json.loads(out.stdout)["objects"]] == ["pen"]
    missing = _cli(["models", "--object", "nothing_here"], tmp_path)
    assert missing.returncode == 1 and "object 'nothing_here' not found" in missing.stdout
