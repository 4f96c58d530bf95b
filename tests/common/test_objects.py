"""The shipped object models: loading, sizes, convex-piece coverage, tags, cache and file errors.

Coverage method: N points uniform in the mesh's bounding box (fixed seed). "Inside the mesh" is
the generalized winding number (> 1/2) of the closed mesh; "inside the pieces" is the half-space
test of each convex piece. The union volume estimate is (fraction inside some piece) x (box
volume), compared with the exact mesh volume (divergence theorem); the coverage is the fraction of
the points inside the mesh that are inside some piece. With N = 12000 the standard error of the
volume estimate is about 1 % of the mesh volume, well inside the 5 % tolerance.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from graspstate.common.models import make_objects
from graspstate.common.models.objects import (
    OBJECT_NAMES,
    OBJECTS_DIR,
    ObjectModel,
    ObjectModelError,
)

N_SAMPLES = 12000
# name: (extent along x, y, z in m, with tolerance), mass range (kg)
SIZES = {
    "ketchup": ((0.065, 0.050, 0.19), (0.30, 0.40)),
    "brush": ((0.050, 0.025, 0.21), (0.08, 0.12)),
    "water": ((0.065, 0.065, 0.21), (0.25, 0.35)),
    "shampoo": ((0.064, 0.040, 0.18), (0.25, 0.35)),
    "pen": ((0.011, 0.011, 0.14), (0.015, 0.025)),
}


def winding_inside(points: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Generalized winding number > 1/2 of the closed mesh (V, F) at ``points`` (N, 3)."""
    out = np.empty(len(points), dtype=bool)
    tri = V[F]  # (M, 3, 3)
    for s in range(0, len(points), 400):
        p = points[s:s + 400]
        A, B, C = (tri[None, :, k, :] - p[:, None, :] for k in range(3))
        la, lb, lc = (np.linalg.norm(X, axis=2) for X in (A, B, C))
        det = np.einsum("nmi,nmi->nm", A, np.cross(B, C))
        den = (la * lb * lc + np.einsum("nmi,nmi->nm", A, B) * lc
               + np.einsum("nmi,nmi->nm", B, C) * la + np.einsum("nmi,nmi->nm", C, A) * lb)
        out[s:s + 400] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi) > 0.5
    return out


def in_pieces(model: ObjectModel, points: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(points), dtype=bool)
    for piece in model.pieces:
        inside |= piece.contains(points)
    return inside


def assert_closed_oriented(V: np.ndarray, F: np.ndarray, what: str) -> None:
    """Every directed edge appears once and its reverse once: watertight and consistently wound."""
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    keys = set(map(tuple, edges))
    assert len(keys) == len(edges), f"{what}: a directed edge is repeated"
    assert all((b, a) in keys for a, b in keys), f"{what}: open or inconsistently wound"


@pytest.fixture(scope="module", params=OBJECT_NAMES)
def model(request: pytest.FixtureRequest) -> ObjectModel:
    return ObjectModel.load(request.param)


def test_loads_with_parts_pieces_and_sizes(model: ObjectModel) -> None:
    (ex, ey, ez), (m_lo, m_hi) = SIZES[model.name]
    lo, hi = model.mesh_vertices.min(axis=0), model.mesh_vertices.max(axis=0)
    np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=1e-6)  # O at the box centre
    ext = hi - lo
    assert ext[2] == pytest.approx(ez, abs=0.01)  # z: the long axis
    assert ext[0] == pytest.approx(ex, abs=0.004) and ext[1] == pytest.approx(ey, abs=0.004)
    assert ext[2] > ext[0] >= ext[1] - 0.003
    assert m_lo <= model.mass_kg <= m_hi and 0.2 <= model.friction <= 1.0
    assert 0.0 < model.volume_m3 < np.prod(ext)
    assert model.radius_m == pytest.approx(np.linalg.norm(model.mesh_vertices, axis=1).max())
    assert model.radius_m >= 0.5 * ext[2]
    assert_closed_oriented(model.mesh_vertices, model.mesh_faces, f"{model.name} mesh")
    assert model.parts
    for part in model.parts:
        assert_closed_oriented(part.vertices, part.faces, f"{model.name} part {part.name}")
        assert part.rgba.shape == (4,) and np.all((part.rgba >= 0) & (part.rgba <= 1))
    assert 1 <= len(model.pieces) <= 16
    for piece in model.pieces:
        assert 4 <= len(piece.vertices_O) <= 128
        assert piece.shape.num_points == len(piece.vertices_O)
        assert piece.volume_m3 > 0.0


def test_pieces_cover_the_mesh(model: ObjectModel) -> None:
    V, F = model.mesh_vertices, model.mesh_faces
    lo, hi = V.min(axis=0), V.max(axis=0)
    pts = np.random.default_rng(7).uniform(lo, hi, size=(N_SAMPLES, 3))
    in_mesh, in_union = winding_inside(pts, V, F), in_pieces(model, pts)
    box_volume = float(np.prod(hi - lo))
    # The winding number agrees with the exact volume: the sampling itself is sound.
    assert in_mesh.mean() * box_volume == pytest.approx(model.volume_m3, rel=0.03)
    union_volume = in_union.mean() * box_volume
    assert union_volume == pytest.approx(model.volume_m3, rel=0.05)
    assert sum(p.volume_m3 for p in model.pieces) >= 0.95 * model.volume_m3
    assert (in_mesh & in_union).sum() / in_mesh.sum() >= 0.95


def test_shampoo_is_non_convex_with_at_least_ten_pieces() -> None:
    m = ObjectModel.load("shampoo")
    assert ConvexHull(m.mesh_vertices).volume > 1.1 * m.volume_m3
    assert len(m.pieces) >= 10


def test_water_body_is_transparent_and_cap_opaque() -> None:
    parts = {p.name: p for p in ObjectModel.load("water").parts}
    assert parts["body"].transparent and parts["body"].rgba[3] < 0.5
    assert not parts["cap"].transparent and parts["cap"].rgba[3] == 1.0


def test_tag_ids_sizes_and_presence() -> None:
    ids = [t.tag_id for n in OBJECT_NAMES for t in ObjectModel.load(n).tags]
    assert len(ids) == len(set(ids)), "tag ids must be distinct across objects"
    for n in OBJECT_NAMES:
        tags = ObjectModel.load(n).tags
        assert (len(tags) == 0) == (n == "pen")
        for t in tags:
            assert t.family == "tag36h11" and 0.02 <= t.size_m <= 0.03


def test_tags_lie_on_the_surface_and_face_outwards(model: ObjectModel) -> None:
    V, F = model.mesh_vertices, model.mesh_faces
    for t in model.tags:
        R, c = t.X_OT[:3, :3], t.X_OT[:3, 3]
        # Corner order: the polygon's normal (right-hand rule) is -z_T, out of the object.
        c0, c1, c2, c3 = t.corners_O
        n = np.cross(c1 - c0, c2 - c1)
        np.testing.assert_allclose(n / np.linalg.norm(n), -R[:, 2], atol=1e-9)
        np.testing.assert_allclose(c1 - c0, t.size_m * R[:, 0], atol=1e-9)  # along +x_T
        np.testing.assert_allclose(c3 - c0, -t.size_m * R[:, 1], atol=1e-9)  # up is -y_T
        np.testing.assert_allclose(t.corners_O.mean(axis=0), c, atol=1e-9)
        if abs(R[2, 2]) < 0.5:  # a tag on the side of the object reads upright
            assert R[2, 1] < -0.9
        # The whole black square is on the surface: 0.3 mm outside the tag plane is outside the
        # object, 0.3 mm inside is inside (neither buried nor floating); corners included.
        g = np.linspace(-0.5, 0.5, 5) * t.size_m
        grid_T = np.array([[x, y, 0.0] for x in g for y in g])
        grid_O = grid_T @ R.T + c
        assert not winding_inside(grid_O - 3e-4 * R[:, 2], V, F).any(), f"tag {t.tag_id} buried"
        assert winding_inside(grid_O + 3e-4 * R[:, 2], V, F).all(), f"tag {t.tag_id} floating"


def test_load_is_cached_by_resolved_path() -> None:
    a = ObjectModel.load("ketchup")
    assert ObjectModel.load("ketchup") is a
    assert ObjectModel.load(OBJECTS_DIR / "ketchup") is a
    assert ObjectModel.load(str(OBJECTS_DIR / "ketchup" / ".." / "ketchup")) is a
    assert not a.mesh_vertices.flags.writeable  # shared instances cannot be altered in place


def copy_object(tmp_path: Path, name: str) -> Path:
    dst = tmp_path / name
    shutil.copytree(OBJECTS_DIR / name, dst)
    return dst


def test_corrupt_piece_file_names_it(tmp_path: Path) -> None:
    d = copy_object(tmp_path, "shampoo")
    bad = d / "pieces" / "piece_03.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv zero 1 0\nf 1 2 3\n")
    with pytest.raises(ObjectModelError, match=r"piece_03\.obj"):
        ObjectModel.load(d)


def test_missing_or_non_convex_piece_names_it(tmp_path: Path) -> None:
    d = copy_object(tmp_path, "ketchup")
    (d / "pieces" / "piece_01.obj").unlink()
    with pytest.raises(ObjectModelError, match=r"piece_01\.obj"):
        ObjectModel.load(d)
    d2 = copy_object(tmp_path / "b", "shampoo")
    shutil.copy(d2 / "mesh.obj", d2 / "pieces" / "piece_00.obj")  # the waisted whole: not convex
    with pytest.raises(ObjectModelError, match=r"piece_00.obj: not an outward-oriented convex"):
        ObjectModel.load(d2)


def test_bad_description_names_object_json(tmp_path: Path) -> None:
    d = copy_object(tmp_path, "brush")
    info = json.loads((d / "object.json").read_text())
    del info["mass_kg"]
    (d / "object.json").write_text(json.dumps(info))
    with pytest.raises(ObjectModelError, match=r"object.json.*mass_kg"):
        ObjectModel.load(d)


def test_assets_are_small_and_up_to_date(tmp_path: Path) -> None:
    total = sum(f.stat().st_size for f in OBJECTS_DIR.rglob("*") if f.is_file())
    assert total <= 3 * 1024 * 1024
    # Regenerating the quick objects gives byte-identical files: the cache matches the generator.
    for name in ("brush", "pen"):
        make_objects.build(make_objects.SPECS[name](), tmp_path)
        shipped = sorted(p.relative_to(OBJECTS_DIR / name) for p in (OBJECTS_DIR / name).rglob("*"))
        fresh = sorted(p.relative_to(tmp_path / name) for p in (tmp_path / name).rglob("*"))
        assert shipped == fresh
        for rel in shipped:
            old, new = OBJECTS_DIR / name / rel, tmp_path / name / rel
            if old.is_file():
                assert old.read_bytes() == new.read_bytes(), f"{old} is stale: regenerate"
