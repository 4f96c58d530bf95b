"""Your own object (``graspstate models add-object``): mesh checks name the problem, a good mesh
gives a folder the loaders read (by path and by name), the coacd cache, tags from YAML, the frame
O, and a simulated grasp of the added object that ``graspstate eval`` scores.

Real files (written with trimesh and the project's OBJ writer) and real coacd, with small coacd
settings (:data:`FAST`) so that each decomposition takes well under a second.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh

from graspstate.common import frames as fr
from graspstate.common.models import object_import as oi
from graspstate.common.models.make_objects import write_obj
from graspstate.common.models.mesh_check import MeshCheckError, ObjectImportError, check_mesh
from graspstate.common.models.objects import (
    OBJECTS_DIR,
    ObjectModel,
    ObjectModelError,
    object_dir,
    read_obj,
    user_objects_dir,
)

FAST = {"resolution": 500, "mcts_iterations": 40, "mcts_nodes": 10, "mcts_max_depth": 2}
KETCHUP_V, KETCHUP_F = read_obj(OBJECTS_DIR / "ketchup" / "mesh.obj")  # metres, in O


def add(name: str, mesh: Path, tmp_path: Path, **kw: object) -> oi.AddedObject:
    """add_object into ``tmp_path/objects/name`` with the fast coacd settings and a cache in
    ``tmp_path/cache``."""
    opts: dict = {"out": tmp_path / "objects" / name, "cache_dir": tmp_path / "cache",
                  "coacd": FAST}
    opts.update(kw)
    return oi.add_object(name, mesh, **opts)


def capsule_file(tmp_path: Path, suffix: str, unit_m: float = 1.0) -> Path:
    """A capsule, radius 20 mm, 120 mm long along its axis, in units of ``unit_m`` metres."""
    mesh = trimesh.creation.capsule(height=0.08 / unit_m, radius=0.02 / unit_m, count=[24, 24])
    path = tmp_path / f"capsule{suffix}"
    mesh.export(path)
    return path


# --- checks: every problem named ------------------------------------------------------------

def test_a_hole_is_named_with_its_boundary_loop(tmp_path: Path) -> None:
    top = int(np.argmax(KETCHUP_V[:, 2]))  # the centre of the cap's top
    around = np.any(KETCHUP_F == top, axis=1)
    path = tmp_path / "holed.obj"
    write_obj(path, KETCHUP_V * 1e3, KETCHUP_F[~around], "ketchup in mm, cap top removed")
    with pytest.raises(MeshCheckError) as info:
        add("holed", path, tmp_path, scale=0.001)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    m = re.search(r"mesh has a hole: boundary loop of (\d+) edges around \(([^)]*)\)", msg)
    assert m, msg
    assert int(m.group(1)) == int(around.sum())  # a vertex's fan: as many rim edges as faces
    centre = np.array([float(x) for x in m.group(2).split(",")])  # in the file's units (mm)
    rim = np.unique(KETCHUP_F[around])
    rim = rim[rim != top]
    assert np.allclose(centre, KETCHUP_V[rim].mean(axis=0) * 1e3, atol=0.01)
    assert not (tmp_path / "objects" / "holed").exists()


def test_two_holes_are_counted() -> None:
    lo, hi = int(np.argmin(KETCHUP_V[:, 2])), int(np.argmax(KETCHUP_V[:, 2]))
    f = KETCHUP_F[~np.any((KETCHUP_F == lo) | (KETCHUP_F == hi), axis=1)]
    with pytest.raises(MeshCheckError, match=r"mesh has 2 holes \(not watertight\): boundary "
                       r"loops of \d+ edges around .*, \d+ edges around"):
        check_mesh(KETCHUP_V, f)


def test_inconsistent_winding_is_named() -> None:
    f = KETCHUP_F.copy()
    flipped = [0, 100, 500]  # three triangles wound against their neighbours
    f[flipped] = f[flipped][:, ::-1]
    with pytest.raises(MeshCheckError) as info:
        check_mesh(KETCHUP_V, f, what="wound.stl")
    msg = str(info.value)
    assert f"inconsistent winding: 3 of {len(f)} triangles are wound against their neighbours" \
        in msg
    assert "hole" not in msg and "\n" not in msg


def test_non_manifold_edge_is_named() -> None:
    a, b = KETCHUP_F[0, 0], KETCHUP_F[0, 1]
    fin = np.vstack([KETCHUP_V, [[0.2, 0.2, 0.2]], [[0.21, 0.2, 0.2]]])
    n = len(KETCHUP_V)
    f = np.vstack([KETCHUP_F, [[a, b, n], [b, a, n + 1]]])  # a fin on an existing edge
    with pytest.raises(MeshCheckError, match=r"not watertight \(non-manifold\): 1 edge shared "
                       r"by more than two triangles"):
        check_mesh(fin, f)


def test_wrong_scale_is_named_with_the_scale_that_fits(tmp_path: Path) -> None:
    path = tmp_path / "ketchup_mm.stl"
    trimesh.Trimesh(KETCHUP_V * 1e3, KETCHUP_F, process=False).export(path)
    with pytest.raises(MeshCheckError) as info:
        add("ketchup_mm", path, tmp_path)  # mm read as metres
    msg = str(info.value)
    assert re.search(r"implausible size: 65000 x 5\d{4} x 190000 mm at --scale 1 ", msg), msg
    assert "try --scale 0.001 (file in mm: 190 mm)" in msg
    with pytest.raises(MeshCheckError, match=r"implausible size: 0\.065 x .* try --scale 1 \(file "
                       r"in m: 190 mm\)"):
        check_mesh(KETCHUP_V, KETCHUP_F, scale=0.001)


def test_inside_out_mesh_is_flipped_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "inside_out.obj"
    write_obj(path, KETCHUP_V, KETCHUP_F[:, ::-1], "inside out")
    added = add("inside_out", path, tmp_path)
    assert any("inside-out" in w for w in added.warnings)
    model = ObjectModel.load(added.directory)
    assert model.volume_m3 == pytest.approx(ObjectModel.load("ketchup").volume_m3, rel=1e-6)


def test_bad_inputs_fail_before_decomposing(tmp_path: Path) -> None:
    good = capsule_file(tmp_path, ".ply")
    with pytest.raises(ObjectImportError, match="shipped object's"):
        add("ketchup", good, tmp_path)
    with pytest.raises(ObjectImportError, match="use letters"):
        add("../x", good, tmp_path)
    with pytest.raises(ObjectImportError, match=r"unsupported mesh format '\.step'"):
        add("x", tmp_path / "x.step", tmp_path)
    with pytest.raises(ObjectImportError, match="coacd parameter 'thresh' unknown"):
        add("x", good, tmp_path, coacd={"thresh": 0.1})
    with pytest.raises(ObjectImportError, match="expected KEY=VALUE"):
        oi.parse_coacd_options(["threshold"])
    assert oi.coacd_params(oi.parse_coacd_options(["threshold=0.02", "merge=false"])) == {
        **oi.coacd_params(), "threshold": 0.02, "merge": False}
    add("x", good, tmp_path)
    with pytest.raises(ObjectImportError, match="exists; --force replaces it"):
        add("x", good, tmp_path)
    (tmp_path / "not_an_object").mkdir()
    (tmp_path / "not_an_object" / "notes.txt").write_text("mine")
    with pytest.raises(ObjectImportError, match="not an object folder"):
        add("x", good, tmp_path, out=tmp_path / "not_an_object", force=True)
    assert (tmp_path / "not_an_object" / "notes.txt").read_text() == "mine"


# --- a good mesh: the folder loads ------------------------------------------------------------

@pytest.mark.parametrize("suffix,unit_m", [(".stl", 0.001), (".ply", 1.0), (".obj", 0.01)])
def test_a_good_mesh_loads_by_path_and_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               suffix: str, unit_m: float) -> None:
    monkeypatch.setenv("GRASPSTATE_DATA", str(tmp_path / "data"))
    path = capsule_file(tmp_path, suffix, unit_m)
    added = oi.add_object("capsule", path, scale=unit_m, coacd=FAST,
                          cache_dir=tmp_path / "cache")
    assert added.directory == tmp_path / "data" / "objects" / "capsule" == oi.default_out("capsule")
    by_path = ObjectModel.load(added.directory)
    assert ObjectModel.load("capsule") is by_path  # by name, under $GRASPSTATE_DATA/objects
    assert by_path.name == "capsule" and [p.name for p in by_path.parts] == ["body"]
    # frame O: the capsule's axis is z, its bounding box centred at the origin; metres
    assert np.ptp(by_path.mesh_vertices, axis=0) == pytest.approx([0.04, 0.04, 0.12], abs=2e-4)
    assert np.abs(by_path.mesh_vertices.min(axis=0) + by_path.mesh_vertices.max(axis=0)).max() \
        < 1e-6
    exact = math.pi * 0.02 ** 2 * 0.08 + 4.0 / 3.0 * math.pi * 0.02 ** 3
    assert by_path.volume_m3 == pytest.approx(exact, rel=0.03)  # a faceted capsule
    assert by_path.mass_kg == pytest.approx(by_path.volume_m3 * 1000.0, abs=1e-4)
    assert len(by_path.pieces) == added.pieces >= 1
    assert added.pieces_volume_m3 == pytest.approx(by_path.volume_m3, rel=0.15)
    assert by_path.source["scale"] == unit_m and by_path.X_MO is not None
    info = json.loads((added.directory / "object.json").read_text())
    assert info["coacd"]["resolution"] == FAST["resolution"] and info["tags"] == []


def test_coacd_cache_hit_on_the_second_run(tmp_path: Path) -> None:
    path = capsule_file(tmp_path, ".stl", 0.001)
    first = add("c1", path, tmp_path, scale=0.001)
    second = add("c2", path, tmp_path, scale=0.001)
    assert not first.cache_hit and second.cache_hit
    assert first.cache_file == second.cache_file and first.cache_file.is_file()
    assert second.decompose_s == 0.0 < first.decompose_s
    meta = json.loads(first.cache_file.with_suffix(".json").read_text())
    assert meta["mesh_sha256"] and meta["scale"] == 0.001
    a, b = ObjectModel.load(first.directory), ObjectModel.load(second.directory)
    assert [p.vertices_O.tolist() for p in a.pieces] == [p.vertices_O.tolist() for p in b.pieces]
    # other options, other key; a corrupt entry is recomputed
    assert not add("c3", path, tmp_path, scale=0.001, coacd={**FAST, "seed": 1}).cache_hit
    first.cache_file.write_bytes(b"not an npz")
    again = add("c4", path, tmp_path, scale=0.001)
    assert not again.cache_hit and add("c5", path, tmp_path, scale=0.001).cache_hit


def test_replacing_an_object_is_seen_by_the_loader(tmp_path: Path) -> None:
    path = capsule_file(tmp_path, ".ply")
    first = add("c", path, tmp_path)
    assert ObjectModel.load(first.directory).mass_kg != 0.5
    add("c", path, tmp_path, mass_kg=0.5, force=True)
    assert ObjectModel.load(first.directory).mass_kg == 0.5


def test_a_rotated_mesh_gets_the_shipped_frame_back(tmp_path: Path) -> None:
    R = fr.matrix_from_rpy([0.3, -0.5, 1.1])
    p = np.array([0.1, -0.2, 0.05])
    X_MO_true = fr.pose(R, p)  # the shipped O placed in the file's frame M
    v_M = fr.transform_points(X_MO_true, KETCHUP_V)
    checked = check_mesh(v_M, KETCHUP_F)
    X_MO = oi.object_frame(checked.vertices_M, checked.faces)
    v_O = fr.transform_points(fr.inverse(X_MO), checked.vertices_M)
    # O is found up to the signs of its axes (a proper rotation): x, y, z as the shipped ones
    signs = np.sign(np.diag(fr.inverse(X_MO)[:3, :3] @ R))
    assert np.prod(signs) == 1.0
    assert np.allclose(v_O, KETCHUP_V * signs, atol=2e-3)
    # the shipped mesh, already in O, keeps its frame exactly
    assert np.allclose(oi.object_frame(KETCHUP_V, KETCHUP_F), np.eye(4), atol=1e-9)


# --- tags ---------------------------------------------------------------------------------

def test_tags_yaml_is_read_into_the_object_frame(tmp_path: Path) -> None:
    box = tmp_path / "box.stl"
    trimesh.creation.box(extents=[40.0, 60.0, 100.0]).export(box)  # mm: the long axis is z
    tags = tmp_path / "tags.yaml"
    tags.write_text(
        "# two tags on the box\n"
        "- id: 7\n  size_m: 0.02\n  frame: mesh\n  position_m: [0.0, 0.03, 0.01]\n"
        "  normal: [0, 1, 0]\n  up: [0, 0, 1]\n"
        "- id: 8\n  size_m: 0.015\n  frame: O\n  position_m: [0.0, 0.0, 0.05]\n"
        "  rpy_deg: [180, 0, 0]\n")
    added = add("box", box, tmp_path, scale=0.001, tags=tags)
    model = ObjectModel.load(added.directory)
    assert added.tags == 2 and [t.tag_id for t in model.tags] == [7, 8]
    # O: z = the mesh's z (100 mm), x = its y (60 mm), y = z x x = -its x
    assert model.X_MO is not None
    assert np.allclose(model.X_MO[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-9)
    t7 = model.tag(7)
    assert np.allclose(t7.X_OT[:3, 3], [0.03, 0.0, 0.01], atol=1e-9)
    assert np.allclose(t7.X_OT[:3, 2], [-1.0, 0.0, 0.0])  # z_T into the box
    assert np.allclose(t7.X_OT[:3, 1], [0.0, 0.0, -1.0])  # y_T down: the top edge is up
    assert t7.size_m == 0.02 and t7.family == "tag36h11"
    assert np.allclose(model.tag(8).X_OT[:3, 2], [0.0, 0.0, -1.0])  # on the top, facing up


@pytest.mark.parametrize("entry,problem", [
    ("- id: 1\n  size_m: 0.02\n  frame: mesh\n  position_m: [0, 0.04, 0]\n"
     "  normal: [0, 1, 0]\n  up: [0, 0, 1]\n", r"tag entry 0 \(id 1\): `position_m` is 10\.0 mm "
     r"from the surface"),
    ("- id: 1\n  size_m: 0.02\n  frame: mesh\n  position_m: [0, 0.03, 0]\n"
     "  normal: [0, -1, 0]\n  up: [0, 0, 1]\n", r"z axis points out of the object"),
    ("- id: 1\n  size_m: 0.02\n  frame: mesh\n  position_m: [0, 0.03, 0]\n  normal: [0, 1, 0]\n",
     r"`normal` needs `up`"),
    ("- id: 1\n  size: 0.02\n", r"unknown key\(s\) `size`"),
    ("- {id: 1, size_m: 0.02, frame: P, position_m: [0, 0.03, 0], rpy_deg: [0, 0, 0]}\n",
     r"`frame` must be `mesh` or `O`"),
    ("- {id: -1, size_m: 0.02, frame: O, position_m: [0, 0, 0.05], rpy_deg: [180, 0, 0]}\n",
     r"`id` must be an integer >= 0"),
    ("id: 1\n", r"expected a list of tags"),
    ("- [unclosed\n", r"cannot read tags"),
])
def test_bad_tags_are_named(tmp_path: Path, entry: str, problem: str) -> None:
    box = tmp_path / "box.stl"
    trimesh.creation.box(extents=[40.0, 60.0, 100.0]).export(box)
    tags = tmp_path / "tags.yaml"
    tags.write_text(entry)
    with pytest.raises(ObjectImportError, match=problem) as info:
        add("box", box, tmp_path, scale=0.001, tags=tags)
    assert str(info.value).startswith(str(tags)) and "\n" not in str(info.value)
    assert not (tmp_path / "cache").exists()  # tags are read before coacd runs


# --- where objects are found ----------------------------------------------------------------

def test_object_dir_order_and_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GRASPSTATE_DATA", str(tmp_path))
    assert user_objects_dir() == tmp_path / "objects"
    assert object_dir("ketchup") == OBJECTS_DIR / "ketchup"
    with pytest.raises(ObjectModelError, match=r"object 'mine' not found; .*"
                       + re.escape(str(tmp_path / "objects" / "mine"))
                       + r".*graspstate models add-object"):
        ObjectModel.load("mine")
    (tmp_path / "objects" / "mine").mkdir(parents=True)
    assert object_dir("mine") == tmp_path / "objects" / "mine"
    monkeypatch.delenv("GRASPSTATE_DATA")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert user_objects_dir() == tmp_path / "xdg" / "graspstate" / "objects"


# --- the simulator grasps it, eval scores it --------------------------------------------------

@pytest.mark.slow
def test_sim_and_eval_run_with_an_added_object(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The ketchup bottle's mesh, exported in mm as STL and added as a user object, grasped by
    the ketchup scenario (5 s, no camera, realism ``paper``) and estimated in ``joints`` mode:
    the estimate ends much closer to the truth than ``rigid`` (the 20 mm initial error)."""
    from graspstate.cli import main
    from graspstate.common.estimation.estimator import Mode
    from graspstate.common.evaluation import evaluate_recording
    from graspstate.services.sim import scenarios
    from graspstate.services.sim.core import SimConfig, Simulation
    from graspstate.services.sim.runner import run_to_recording

    stl = tmp_path / "bottle_mm.stl"
    trimesh.Trimesh(KETCHUP_V * 1e3, KETCHUP_F, process=False).export(stl)
    added = add("bottle", stl, tmp_path, scale=0.001, coacd={**FAST, "threshold": 0.05})
    assert np.allclose(added.X_MO, np.eye(4), atol=1e-9)  # the scenario's X_WO fits as is
    scenario = dataclasses.replace(scenarios.get("ketchup"), object_name=str(added.directory))
    config = SimConfig(duration_s=5.0, camera=False)
    rec = tmp_path / "bottle.mcap"
    run_to_recording("ketchup", rec, config, simulation=Simulation(scenario, config))

    result = evaluate_recording(rec, modes=[Mode.JOINTS, Mode.RIGID])
    joints, rigid = result.results
    assert joints.steps > 900 and math.isfinite(joints.terminal_pos_err_mm)
    assert joints.terminal_pos_err_mm < 25.0 and joints.terminal_rot_err_deg < 20.0
    assert joints.terminal_pos_err_mm < 0.6 * rigid.terminal_pos_err_mm

    assert main(["eval", str(rec), "--modes", "joints", "--json"]) == 0
    (scored,) = json.loads(capsys.readouterr().out)["recordings"]
    assert scored["results"][0]["terminal_pos_err_mm"] == pytest.approx(
        joints.terminal_pos_err_mm, abs=1e-3)
