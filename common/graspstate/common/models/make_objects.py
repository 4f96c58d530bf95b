"""Generate the object assets: meshes, render parts, coacd convex pieces, tags, ``object.json``.

Run ``python -m graspstate.common.models.make_objects [--only NAME ...]``. Deterministic: the same
code gives the same files (coacd runs with a fixed seed). Everything is built in metres in a
construction frame with z along the long axis, then shifted so that the object frame ``O`` has its
origin at the centre of the bounding box (see :mod:`graspstate.common.models.objects` for ``O``,
the tag frame ``T`` and the file layout).

Shapes are sized like the objects of Pfanne et al. (2018): lofted superellipse sections for the
bottles (watertight by construction), boxes and cylinders from manifold3d; render parts are made
disjoint by boolean differences and the whole mesh is their union. The convex pieces are computed
here once and cached as files: the loader never runs coacd.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import coacd
import manifold3d as mf
import numpy as np
from scipy.spatial import ConvexHull

from graspstate.common.log import get_logger, setup_logging
from graspstate.common.resources import package_path

_LOG = get_logger("models.make_objects")
OUT_DIR = package_path("graspstate.common.models") / "objects"
TAG_FAMILY = "tag36h11"
# tag36h11: 8 cells of black border square inside a 10-cell white quiet zone.
TAG_WHITE_OVER_BLACK = 10.0 / 8.0
TAG_PATCH_MARGIN_M = 0.002  # patch beyond the white quiet zone, each side
TAG_PATCH_DEPTH_M = 0.008  # how far the flat patch reaches into the body (covers the sagitta)
TAG_STANDOFF_M = 0.0005  # patch face this far outside the outermost body point under it
COACD_DEFAULTS = {"threshold": 0.05, "max_convex_hull": -1, "preprocess_mode": "off",
                  "resolution": 2000, "mcts_nodes": 20, "mcts_iterations": 150,
                  "mcts_max_depth": 3, "merge": True, "decimate": True, "max_ch_vertex": 128,
                  "seed": 0}
SEGMENTS = 48  # around a bottle: chord error r (1 - cos(pi / 48)) ~ 0.07 mm at r = 3.25 cm


@dataclass(frozen=True)
class Section:
    """One superellipse cross-section of a loft at height ``z`` (m), centred at ``(cx, cy)``.

    Semi-axes may differ on either side (``xp`` towards +x, ``xn`` towards -x, same for y), which
    makes asymmetric sections; ``n`` is the superellipse exponent (2 = ellipse, larger = boxier).
    """

    z: float
    xp: float
    xn: float
    yp: float
    yn: float
    cx: float = 0.0
    cy: float = 0.0
    n: float = 2.0


def sec(z: float, a: float, b: float, n: float = 2.0, cx: float = 0.0) -> Section:
    """A symmetric section with semi-axes ``a`` (x) and ``b`` (y), in cm for brevity."""
    return Section(z * 0.01, a * 0.01, a * 0.01, b * 0.01, b * 0.01, cx * 0.01, 0.0, n)


def loft(sections: list[Section], segments: int = SEGMENTS) -> mf.Manifold:
    """A watertight solid through the rings of ``sections`` (ordered by z), capped at both ends."""
    th = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    rings = []
    for q in sections:
        e = 2.0 / q.n
        x = q.cx + np.where(c >= 0, q.xp, q.xn) * np.sign(c) * np.abs(c) ** e
        y = q.cy + np.where(s >= 0, q.yp, q.yn) * np.sign(s) * np.abs(s) ** e
        rings.append(np.column_stack([x, y, np.full(segments, q.z)]))
    S, K = len(rings), segments
    bottom = [sections[0].cx, sections[0].cy, sections[0].z]
    top = [sections[-1].cx, sections[-1].cy, sections[-1].z]
    verts = np.vstack([*rings, bottom, top])
    i = np.arange(K)
    j = (i + 1) % K
    tris = []
    for r in range(S - 1):
        a, b = r * K, (r + 1) * K
        tris += [np.column_stack([a + i, a + j, b + j]), np.column_stack([a + i, b + j, b + i])]
    tris.append(np.column_stack([np.full(K, S * K), j, i]))
    tris.append(np.column_stack([np.full(K, S * K + 1), (S - 1) * K + i, (S - 1) * K + j]))
    mesh = mf.Mesh64(vert_properties=np.ascontiguousarray(verts, dtype=np.float64),
                     tri_verts=np.ascontiguousarray(np.vstack(tris), dtype=np.uint64))
    solid = mf.Manifold(mesh)
    if solid.is_empty() or solid.volume() <= 0.0:
        raise RuntimeError(f"loft produced an invalid solid ({solid.status()})")
    return solid


def box(size_cm: tuple[float, float, float], center_cm: tuple[float, float, float]) -> mf.Manifold:
    """An axis-aligned box of edge lengths ``size_cm`` centred at ``center_cm``."""
    return mf.Manifold.cube(np.array(size_cm) * 0.01, True).translate(np.array(center_cm) * 0.01)


def cylinder(r_cm: float, z0_cm: float, z1_cm: float, r_top_cm: float | None = None,
             segments: int = SEGMENTS) -> mf.Manifold:
    """A z-aligned cylinder (or cone frustum up to ``r_top_cm``) from ``z0_cm`` to ``z1_cm``."""
    r1 = r_cm if r_top_cm is None else r_top_cm
    return mf.Manifold.cylinder((z1_cm - z0_cm) * 0.01, r_cm * 0.01, r1 * 0.01, segments,
                                False).translate([0.0, 0.0, z0_cm * 0.01])


def mesh_arrays(solid: mf.Manifold) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and triangles (M, 3) of a manifold solid."""
    m = solid.to_mesh64()
    v = np.asarray(m.vert_properties[:, :3], dtype=float)
    return v, np.asarray(m.tri_verts, dtype=np.int64)


@dataclass(frozen=True)
class TagSpec:
    """A tag to place: id, size (edge of the black border, m), centre guess, outward normal, up."""

    tag_id: int
    size_m: float
    center_cm: tuple[float, float, float]
    normal: tuple[float, float, float]  # outward from the object at the tag
    up: tuple[float, float, float]  # direction of the tag's top edge (-y_T) as printed
    flat: bool = False  # True: on a flat face of the body, no patch


@dataclass
class ObjectSpec:
    """Everything the generator needs for one object."""

    name: str
    mass_kg: float
    friction: float
    parts: list[tuple[str, mf.Manifold, tuple[float, float, float, float], bool]]
    tags: list[TagSpec] = field(default_factory=list)
    coacd: dict = field(default_factory=dict)
    note: str = ""


def tag_pose(spec: TagSpec, body: mf.Manifold) -> tuple[np.ndarray, mf.Manifold | None]:
    """``X_ST`` of a tag in the construction frame S, and its flat patch (None on a flat face).

    T: origin at the tag centre, x right, y down as the printed tag is seen from the front, z into
    the object (libapriltag's convention). On a curved body the tag plane is the outer face of a
    flat slab ``TAG_PATCH_DEPTH_M`` thick, ``TAG_STANDOFF_M`` outside the outermost body vertex
    under the slab's footprint; on a flat face the tag plane is the face through ``center_cm``.
    """
    n = np.asarray(spec.normal, float) / np.linalg.norm(spec.normal)
    up = np.asarray(spec.up, float)
    y_t = -(up - (up @ n) * n)
    y_t /= np.linalg.norm(y_t)
    z_t = -n
    X = np.eye(4)
    X[:3, :3] = np.column_stack([np.cross(y_t, z_t), y_t, z_t])
    c = np.asarray(spec.center_cm, float) * 0.01
    X[:3, 3] = c
    if spec.flat:
        return X, None
    half = 0.5 * spec.size_m * TAG_WHITE_OVER_BLACK + TAG_PATCH_MARGIN_M
    # The outermost point of the body under the footprint: a linear function's maximum over the
    # body clipped to the footprint prism is at one of the clipped solid's vertices.
    prism = mf.Manifold.cube([2 * half, 2 * half, 0.07], True).translate([0.0, 0.0, -0.015])
    clipped = body ^ prism.transform(X[:3, :])
    if clipped.is_empty():
        raise RuntimeError(f"tag {spec.tag_id}: no body surface under its patch")
    X[:3, 3] = c + (float(np.max((mesh_arrays(clipped)[0] - c) @ n)) + TAG_STANDOFF_M) * n
    slab = mf.Manifold.cube([2 * half, 2 * half, TAG_PATCH_DEPTH_M], True)
    return X, slab.translate([0.0, 0.0, 0.5 * TAG_PATCH_DEPTH_M]).transform(X[:3, :])


def tag_corners(X_OT: np.ndarray, size_m: float) -> np.ndarray:
    """Corners (4, 3) in O, libapriltag's order.

    In (x_T, y_T): (-s/2, +s/2), (+s/2, +s/2), (+s/2, -s/2), (-s/2, -s/2).
    """
    h = 0.5 * size_m
    c_T = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    return c_T @ X_OT[:3, :3].T + X_OT[:3, 3]


def outward_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of ``points``: its vertices and outward-oriented triangles indexing them."""
    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    v, f = points[used], remap[hull.simplices]
    centre = v.mean(axis=0)
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", nrm, v[f[:, 0]] - centre) < 0
    f[flip] = f[flip][:, ::-1]
    return v, f


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, comment: str) -> None:
    """A minimal OBJ: ``v`` lines in metres (1 µm resolution) and 1-based triangle ``f`` lines."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"# {comment}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def decompose(vertices: np.ndarray, faces: np.ndarray, params: dict) -> list[np.ndarray]:
    """coacd convex pieces of the mesh: a list of piece vertex arrays (K_i, 3)."""
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), **params)
    return [np.asarray(v, dtype=float) for v, _ in parts]


def secx(z: float, xp: float, xn: float, yp: float, yn: float, cx: float = 0.0,
         n: float = 2.0) -> Section:
    """An asymmetric section, lengths in cm."""
    return Section(z * 0.01, xp * 0.01, xn * 0.01, yp * 0.01, yn * 0.01, cx * 0.01, 0.0, n)


WHITE = (0.95, 0.95, 0.95, 1.0)


def ketchup() -> ObjectSpec:
    """Squeeze bottle, 19 cm, oval 6.5 x 5 cm section, flip cap; tags front and back."""
    prof = [(0.0, 0.88), (0.4, 0.96), (1.0, 1.0), (11.0, 1.0), (13.0, 0.93), (14.5, 0.75),
            (15.5, 0.52), (16.0, 0.45)]
    body = loft([sec(z, 3.25 * k, 2.5 * k, 2.4) for z, k in prof])
    cap = loft([sec(15.7, 1.5, 1.5), sec(18.5, 1.5, 1.5), sec(18.85, 1.35, 1.35),
                sec(19.0, 1.1, 1.1)])
    return ObjectSpec(
        "ketchup", 0.35, 0.5,
        [("body", body, (0.78, 0.08, 0.05, 1.0), False), ("cap", cap, WHITE, False)],
        [TagSpec(0, 0.025, (0.0, 2.5, 8.5), (0, 1, 0), (0, 0, 1)),
         TagSpec(1, 0.025, (0.0, -2.5, 8.5), (0, -1, 0), (0, 0, 1))],
        {"threshold": 0.02})


def brush() -> ObjectSpec:
    """Handle 14 x 2.5 x 1.5 cm and head 7 x 5 x 2.5 cm (bristles on +y); tags on the back (-y)."""
    handle = box((2.5, 1.5, 14.5), (0.0, 0.0, 7.25))
    head = box((5.0, 2.5, 7.0), (0.0, 0.0, 17.5))
    return ObjectSpec(
        "brush", 0.1, 0.6,
        [("handle", handle, (0.45, 0.27, 0.12, 1.0), False),
         ("head", head, (0.15, 0.15, 0.18, 1.0), False)],
        [TagSpec(2, 0.025, (0.0, -1.25, 17.5), (0, -1, 0), (0, 0, 1), flat=True),
         TagSpec(3, 0.02, (0.0, -0.75, 6.0), (0, -1, 0), (0, 0, 1), flat=True)],
        {"threshold": 0.05})


def water() -> ObjectSpec:
    """Bottle 21 cm, 6.5 cm diameter, transparent body, opaque cap and label band with tags."""
    prof = [(0.0, 3.0), (0.4, 3.2), (1.0, 3.25), (14.0, 3.25), (16.0, 2.9), (17.5, 2.0),
            (18.3, 1.35), (18.8, 1.35)]
    body = loft([sec(z, r, r) for z, r in prof])
    label = cylinder(3.30, 7.0, 12.0)
    cap = cylinder(1.8, 18.4, 21.0)  # wide enough for the 2 cm top tag with its quiet zone
    return ObjectSpec(
        "water", 0.3, 0.4,
        [("body", body, (0.80, 0.90, 1.0, 0.30), True),
         ("label", label, (0.10, 0.35, 0.80, 1.0), False),
         ("cap", cap, (0.05, 0.25, 0.75, 1.0), False)],
        [TagSpec(4, 0.025, (0.0, 3.3, 9.5), (0, 1, 0), (0, 0, 1)),
         TagSpec(5, 0.025, (0.0, -3.3, 9.5), (0, -1, 0), (0, 0, 1)),
         TagSpec(6, 0.02, (0.0, 0.0, 21.0), (0, 0, 1), (0, 1, 0), flat=True)],
        {"threshold": 0.02},
        "cap top tag on the flat cap face; label tags on flat patches over the label band")


def shampoo() -> ObjectSpec:
    """Free-form bottle, 18 cm: waisted, curved spine, front/back asymmetric section."""
    body = loft([
        secx(0.0, 2.9, 2.9, 1.9, 1.7, 0.0, 2.6), secx(0.5, 3.1, 3.1, 2.0, 1.8, 0.0, 2.6),
        secx(2.0, 3.2, 3.2, 2.05, 1.85, 0.1, 2.6), secx(5.0, 2.8, 2.8, 1.8, 1.6, 0.3, 2.4),
        secx(7.5, 2.2, 2.3, 1.45, 1.35, 0.4, 2.2), secx(10.0, 2.7, 2.8, 1.9, 1.6, 0.2, 2.4),
        secx(12.5, 3.0, 2.9, 2.1, 1.7, 0.0, 2.6), secx(14.0, 2.7, 2.6, 1.9, 1.5, -0.1, 2.4),
        secx(15.2, 1.8, 1.7, 1.3, 1.1, -0.2, 2.2), secx(15.8, 1.1, 1.1, 0.9, 0.9, -0.25)])
    cap = loft([secx(15.6, 1.15, 1.15, 1.0, 1.0, -0.25), secx(17.4, 1.15, 1.15, 1.0, 1.0, -0.25),
                secx(18.0, 0.9, 0.9, 0.8, 0.8, -0.1)])
    return ObjectSpec(
        "shampoo", 0.3, 0.5,
        [("body", body, (0.10, 0.55, 0.55, 1.0), False), ("cap", cap, WHITE, False)],
        [TagSpec(7, 0.025, (0.0, 2.1, 11.5), (0, 1, 0), (0, 0, 1)),
         TagSpec(8, 0.025, (0.0, -1.7, 11.5), (0, -1, 0), (0, 0, 1))],
        {"threshold": 0.015})


def pen() -> ObjectSpec:
    """Pen 14 cm, 1.1 cm diameter, conical tip; too small for a tag (as in the paper)."""
    body = cylinder(0.45, 0.0, 0.3, 0.55, 24) + cylinder(0.55, 0.3, 12.0, None, 24)
    tip = cylinder(0.55, 12.0, 14.0, 0.08, 24)
    return ObjectSpec("pen", 0.02, 0.4,
                      [("body", body, (0.10, 0.20, 0.70, 1.0), False),
                       ("tip", tip, (0.75, 0.75, 0.78, 1.0), False)], [], {"threshold": 0.05})


SPECS = {"ketchup": ketchup, "brush": brush, "water": water, "shampoo": shampoo, "pen": pen}


def build(spec: ObjectSpec, out_root: Path = OUT_DIR) -> dict:
    """Write the files of one object under ``out_root/<name>/``; returns its ``object.json``."""
    parts = list(spec.parts)
    outer = mf.Manifold.batch_boolean([p[1] for p in parts], mf.OpType.Add)
    tags = [tag_pose(t, outer) for t in spec.tags]
    patches = [p for _, p in tags if p is not None]
    if patches:
        parts.append(("tag_patch", mf.Manifold.batch_boolean(patches, mf.OpType.Add), WHITE, False))
    # Disjoint render parts: each part loses what later parts (cap, label, patch) occupy.
    solids = [p[1] for p in parts]
    for i in range(len(solids) - 1):
        solids[i] = solids[i] - mf.Manifold.batch_boolean(solids[i + 1:], mf.OpType.Add)
    whole = mf.Manifold.batch_boolean(solids, mf.OpType.Add)
    lo, hi = whole.bounding_box()[:3], whole.bounding_box()[3:]
    shift = -0.5 * (np.array(lo) + np.array(hi))
    odir = out_root / spec.name
    shutil.rmtree(odir, ignore_errors=True)
    v, f = mesh_arrays(whole.translate(shift))
    write_obj(odir / "mesh.obj", v, f, f"{spec.name}: whole object, frame O, metres")
    info_parts = []
    for (pname, _, rgba, transparent), solid in zip(parts, solids, strict=True):
        pv, pf = mesh_arrays(solid.translate(shift))
        write_obj(odir / "parts" / f"{pname}.obj", pv, pf, f"{spec.name}: part {pname}")
        info_parts.append({"name": pname, "file": f"parts/{pname}.obj", "rgba": list(rgba),
                           "transparent": transparent})
    params = {**COACD_DEFAULTS, **spec.coacd}
    pieces = []
    for k, pts in enumerate(decompose(v, f, params)):
        # Hull of the points as written (1 µm), so the stored faces are exactly convex.
        hv, hf = outward_hull(np.round(pts, 6))
        name = f"pieces/piece_{k:02d}.obj"
        write_obj(odir / name, hv, hf, f"{spec.name}: convex piece {k} (coacd)")
        pieces.append(name)
    info_tags = []
    for t, (X_ST, _) in zip(spec.tags, tags, strict=True):
        X_OT = X_ST.copy()
        X_OT[:3, 3] += shift
        info_tags.append({"family": TAG_FAMILY, "tag_id": t.tag_id, "size_m": t.size_m,
                          "X_OT": np.round(X_OT, 9).tolist(),
                          "corners_O": np.round(tag_corners(X_OT, t.size_m), 9).tolist()})
    info = {
        "name": spec.name, "mass_kg": spec.mass_kg, "friction": spec.friction,
        "frame": "O: origin at the bounding-box centre, z along the long axis, metres",
        "tag_convention": ("size_m: edge of the black border square (libapriltag tagsize); "
                           "T: x right, y down as seen from the front, z into the object; "
                           "corners_O in libapriltag order (-s/2,+s/2),(+s/2,+s/2),(+s/2,-s/2),"
                           "(-s/2,-s/2) in (x_T, y_T)"),
        "note": spec.note, "parts": info_parts, "pieces": pieces, "tags": info_tags,
        "coacd": params,
    }
    (odir / "object.json").write_text(json.dumps(info, indent=1) + "\n")
    _LOG.info("%s: %d parts, %d pieces, %d tags, volume %.1f cm^3", spec.name, len(info_parts),
              len(pieces), len(info_tags), whole.volume() * 1e6)
    return info


def main(argv: list[str] | None = None) -> int:
    """Regenerate the objects named by ``--only`` (default: all)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=sorted(SPECS), default=None)
    ap.add_argument("--out", type=Path, default=OUT_DIR)
    args = ap.parse_args(argv)
    setup_logging()
    t0 = time.perf_counter()
    for name in args.only or list(SPECS):
        build(SPECS[name](), args.out)
    _LOG.info("generated in %.1f s", time.perf_counter() - t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
