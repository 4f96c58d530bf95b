"""Read a user's triangle mesh (``.obj``, ``.stl``, ``.ply``) and check that it can be an object.

The first step of ``graspstate models add-object`` (:mod:`graspstate.common.models.object_import`).
Prints nothing; a problem raises :class:`MeshCheckError`, whose message is one line: the file,
then every problem found, ``; ``-separated, each naming where it is.

Frames and units. The file's coordinates are in its own units (often mm); ``scale`` turns them
into metres, and the file's frame with metre coordinates is ``M``. Places in error messages are
given in the **file's** units (what a user sees in a mesh editor).

Checks (:func:`check_mesh`):

- non-degenerate: finite coordinates, at least 4 triangles, no triangle with a repeated corner,
  no zero-area triangle (area <= :data:`ZERO_AREA_REL` of the squared bounding-box diagonal),
  no triangle twice, a non-zero enclosed volume;
- watertight: every edge shared by exactly two triangles. A hole is named by its boundary loop:
  ``mesh has a hole: boundary loop of N edges around (x, y, z) (radius r)``; an edge shared by
  three or more triangles is ``not watertight (non-manifold): ...``;
- consistent winding: no edge used twice in the same direction (``inconsistent winding: ...``,
  with how many triangles are wound against their neighbours);
- plausible size: the largest bounding-box extent, after ``scale``, within
  :data:`PLAUSIBLE_EXTENT_M` (5 mm to 0.5 m); the message gives the size and the ``--scale``
  values that would fit (a mesh in mm, cm, inches or m);
- inside-out (negative enclosed volume: every triangle wound inwards) is **fixed**, with a
  warning: after the checks above the winding is consistent, so reversing every triangle is
  unambiguous.

Vertices at exactly the same position are joined when the mesh is not closed without that (STL
stores each triangle's corners separately; many OBJ exporters split vertices at texture seams).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from graspstate.common.models.objects import ObjectModelError, mesh_volume, read_obj

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

MESH_SUFFIXES = (".obj", ".stl", ".ply")
PLAUSIBLE_EXTENT_M = (0.005, 0.5)  # largest bounding-box extent after scale, m
UNIT_HINTS = (("mm", 0.001), ("cm", 0.01), ("inches", 0.0254), ("m", 1.0))
ZERO_AREA_REL = 1e-12  # zero-area triangle: area <= this x (bounding-box diagonal)^2
MAX_NAMED = 3  # holes / places named in a message; the rest are counted


class ObjectImportError(ValueError):
    """An unusable input to add-object (mesh, option, tags file, output folder); the message is
    one line naming the file or option and the problem."""


class MeshCheckError(ObjectImportError):
    """The mesh fails :func:`check_mesh`; ``problems`` holds one line per problem."""

    def __init__(self, what: str, problems: list[str]) -> None:
        self.what = what
        self.problems = tuple(problems)
        super().__init__(f"{what}: {'; '.join(problems)}")


@dataclass(frozen=True)
class MeshFile:
    """A mesh as read: vertices (N, 3) in the file's units, triangles (M, 3), the SHA-256 (hex)
    of the file's bytes."""

    path: Path
    vertices: F64
    faces: I64
    sha256: str


@dataclass(frozen=True)
class CheckedMesh:
    """A mesh that passed :func:`check_mesh`, in M (metres): vertices (N, 3), outward-wound
    triangles (M, 3), enclosed volume (m^3), bounding-box extent (3,) along M's axes (m),
    whether it was flipped (inside-out) or had coincident vertices joined, how many separate
    closed shells it has, and warnings (one line each)."""

    vertices_M: F64
    faces: I64
    volume_m3: float
    extent_m: F64
    flipped: bool
    merged: bool
    shells: int
    warnings: tuple[str, ...]


# --- reading --------------------------------------------------------------------------------

def read_mesh(path: Path | str) -> MeshFile:
    """Vertices (file units) and triangles of an ``.obj`` (the project's reader), ``.stl`` or
    ``.ply`` (trimesh, without any repair). Raises :class:`ObjectImportError` naming the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ObjectImportError(f"{path}: unsupported mesh format {suffix or '(none)'!r}; "
                                f"use one of {', '.join(MESH_SUFFIXES)}")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ObjectImportError(f"{path}: cannot read ({e.strerror or e})") from e
    if suffix == ".obj":
        try:
            v, f = read_obj(path)
        except ObjectModelError as e:
            raise ObjectImportError(str(e)) from e
    else:
        import trimesh  # models extra; only for these formats

        try:
            mesh = trimesh.load_mesh(str(path), process=False)
        except Exception as e:  # trimesh raises many types for malformed files
            raise ObjectImportError(f"{path}: cannot read as {suffix[1:]} ({e})") from e
        if not isinstance(mesh, trimesh.Trimesh):
            raise ObjectImportError(f"{path}: not a single triangle mesh "
                                    f"({type(mesh).__name__})")
        v = np.asarray(mesh.vertices, dtype=float).reshape(-1, 3)
        f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        if len(f) == 0:
            raise ObjectImportError(f"{path}: no triangles")
    return MeshFile(path, v, f, hashlib.sha256(data).hexdigest())


def merge_coincident(vertices: F64, faces: I64) -> tuple[F64, I64]:
    """Join vertices at exactly the same position and drop unreferenced ones (vertex order:
    sorted by position)."""
    used = np.unique(faces)
    uniq, inverse = np.unique(vertices[used], axis=0, return_inverse=True)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.asarray(inverse, dtype=np.int64).reshape(-1)
    return uniq, remap[faces]


def compact(vertices: F64, faces: I64) -> tuple[F64, I64]:
    """Drop unreferenced vertices, keeping the order of the rest."""
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


# --- topology -------------------------------------------------------------------------------

@dataclass(frozen=True)
class EdgeTopology:
    """Edges of a triangle mesh: ``boundary`` (B, 2) directed edges used by one triangle only,
    ``non_manifold`` (K, 2) undirected edges used by more than two, ``same_direction`` (W, 2)
    edges shared by two triangles that both use them in the same direction (inconsistent
    winding)."""

    boundary: I64
    non_manifold: I64
    same_direction: I64

    @property
    def closed_and_consistent(self) -> bool:
        return not (len(self.boundary) or len(self.non_manifold) or len(self.same_direction))


def _directed_edges(faces: I64) -> I64:
    """(3M, 2): edge k of triangle t is row ``k * M + t``."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])


def edge_topology(faces: I64) -> EdgeTopology:
    """Classify the edges of ``faces`` (M, 3) (see :class:`EdgeTopology`)."""
    directed = _directed_edges(faces)
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    per_edge = counts[np.asarray(inv).reshape(-1)]
    # Winding is judged on the manifold edges only (a non-manifold edge is reported as such).
    uniq_d, counts_d = np.unique(directed[per_edge == 2], axis=0, return_counts=True)
    nm = np.unique(und[per_edge > 2], axis=0)
    return EdgeTopology(boundary=directed[per_edge == 1], non_manifold=nm.reshape(-1, 2),
                        same_direction=uniq_d[counts_d > 1].reshape(-1, 2))


def boundary_loops(boundary: I64) -> list[I64]:
    """The holes: per connected set of boundary edges ``boundary`` (B, 2), the rows of
    ``boundary`` it holds (its edges); largest first."""
    if len(boundary) == 0:
        return []
    verts, local = np.unique(boundary, return_inverse=True)
    local = np.asarray(local).reshape(-1, 2)
    n = len(verts)
    graph = coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(n, n))
    k, labels = connected_components(graph, directed=False)
    edge_label = labels[local[:, 0]]
    loops = [np.flatnonzero(edge_label == i) for i in range(k)]
    return sorted(loops, key=len, reverse=True)


def misoriented_faces(faces: I64) -> int:
    """How many triangles are wound against their neighbours: orientations propagated over the
    edges shared by exactly two triangles; per connected patch the smaller class counts."""
    m = len(faces)
    directed = _directed_edges(faces)
    owner = np.tile(np.arange(m), 3)
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    inv = np.asarray(inv).reshape(-1)
    two = np.flatnonzero(counts[inv] == 2)
    order = two[np.argsort(inv[two], kind="stable")]  # the two uses of each edge, adjacent
    e1, e2 = order[0::2], order[1::2]
    # The same direction in both triangles: they are wound oppositely (parity 1).
    parity = (directed[e1, 0] == directed[e2, 0]).astype(np.int8)
    a, b = owner[e1], owner[e2]
    adj: list[list[tuple[int, int]]] = [[] for _ in range(m)]
    for i, j, s in zip(a.tolist(), b.tolist(), parity.tolist(), strict=True):
        adj[i].append((j, s))
        adj[j].append((i, s))
    side = np.full(m, -1, dtype=np.int8)
    total = 0
    for start in range(m):
        if side[start] >= 0:
            continue
        side[start] = 0
        stack, patch = [start], [start]
        while stack:
            i = stack.pop()
            for j, s in adj[i]:
                if side[j] < 0:
                    side[j] = side[i] ^ s
                    stack.append(j)
                    patch.append(j)
        ones = int(side[patch].sum())
        total += min(ones, len(patch) - ones)
    return total


# --- checks ---------------------------------------------------------------------------------

def _fmt(p: F64) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in p) + ")"


def _mm(x: float) -> str:
    """A length in mm, 3-4 significant digits, without exponent (65000, 190, 0.065)."""
    return f"{x:.0f}" if abs(x) >= 1000.0 else f"{x:.4g}"


def scale_hints(extent: float, scale: float) -> list[str]:
    """``--scale`` values (with the unit they assume) that bring a largest extent ``extent``
    (file units) within :data:`PLAUSIBLE_EXTENT_M`, other than ``scale``."""
    lo, hi = PLAUSIBLE_EXTENT_M
    return [f"--scale {s:g} (file in {unit}: {_mm(extent * s * 1e3)} mm)"
            for unit, s in UNIT_HINTS if s != scale and lo <= extent * s <= hi]


def topology_problems(v: F64, f: I64, topo: EdgeTopology | None = None) -> list[str]:
    """Watertight, manifold and winding problems of (v, f), one line each, places in v's
    units."""
    topo = edge_topology(f) if topo is None else topo
    problems: list[str] = []
    if len(topo.boundary):
        loops = boundary_loops(topo.boundary)
        named = []
        for edges in loops[:MAX_NAMED]:
            pts = v[np.unique(topo.boundary[edges])]
            c = pts.mean(axis=0)
            r = float(np.max(np.linalg.norm(pts - c, axis=1)))
            named.append(f"{len(edges)} edges around {_fmt(c)} (radius {r:.3g}, file units)")
        more = f", and {len(loops) - MAX_NAMED} more" if len(loops) > MAX_NAMED else ""
        head = ("mesh has a hole: boundary loop of " if len(loops) == 1 else
                f"mesh has {len(loops)} holes (not watertight): boundary loops of ")
        problems.append(head + ", ".join(named) + more)
    if len(topo.non_manifold):
        mids = [_fmt(v[e].mean(axis=0)) for e in topo.non_manifold[:MAX_NAMED]]
        k = len(topo.non_manifold)
        problems.append(f"not watertight (non-manifold): {k} edge{'s' if k > 1 else ''} shared "
                        f"by more than two triangles, e.g. at {', '.join(mids)}")
    if len(topo.same_direction):
        mids = [_fmt(v[e].mean(axis=0)) for e in topo.same_direction[:MAX_NAMED]]
        problems.append(f"inconsistent winding: {misoriented_faces(f)} of {len(f)} triangles "
                        f"are wound against their neighbours ({len(topo.same_direction)} edges "
                        f"used twice in the same direction, e.g. at {', '.join(mids)})")
    return problems


def _degenerate_problems(v: F64, f: I64) -> tuple[list[str], NDArray[np.bool_]]:
    """Repeated-corner, zero-area and duplicate triangles; and which have no repeated corner."""
    problems = []
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                axis=1)
    zero = ~repeated & (area <= ZERO_AREA_REL * diag ** 2)
    for mask, label in ((repeated, "with a repeated corner"), (zero, "of zero area")):
        if mask.any():
            places = [_fmt(v[t].mean(axis=0)) for t in f[mask][:MAX_NAMED]]
            problems.append(f"degenerate: {int(mask.sum())} triangles {label}, e.g. at "
                            f"{', '.join(places)}")
    _, first, counts = np.unique(np.sort(f, axis=1), axis=0, return_index=True,
                                 return_counts=True)
    if (counts > 1).any():
        places = [_fmt(v[f[i]].mean(axis=0)) for i in first[counts > 1][:MAX_NAMED]]
        problems.append(f"degenerate: {int((counts > 1).sum())} triangles appear more than "
                        f"once, e.g. at {', '.join(places)}")
    return problems, ~repeated


def size_problem(extent_file: F64, scale: float) -> str | None:
    """The implausible-size line for a bounding box ``extent_file`` (3,) (file units) at
    ``scale``, with the ``--scale`` values that would fit; None when it is plausible."""
    largest = float(np.max(extent_file))
    lo, hi = PLAUSIBLE_EXTENT_M
    if lo <= largest * scale <= hi:
        return None
    hints = scale_hints(largest, scale)
    size = " x ".join(_mm(x * scale * 1e3) for x in extent_file)
    return (f"implausible size: {size} mm at --scale {scale:g} (an object is {lo * 1e3:g} mm "
            f"to {hi * 1e3:g} mm); " + ("try " + " or ".join(hints) if hints else
                                        "no common unit (mm, cm, inches, m) fits: set --scale"))


def check_mesh(vertices: F64, faces: I64, scale: float = 1.0, what: str = "mesh") -> CheckedMesh:
    """Check a mesh given in a file's units (module docstring) and return it in M (metres =
    file units x ``scale``), outward-wound. Raises :class:`MeshCheckError` naming ``what`` and
    every problem found; places are in the file's units."""
    if not (math.isfinite(scale) and scale > 0.0):
        raise ObjectImportError(f"--scale must be a positive number, got {scale:g}")
    v = np.asarray(vertices, dtype=float).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not np.all(np.isfinite(v)):
        raise MeshCheckError(what, ["non-finite vertex coordinates"])
    if len(f) < 4 or f.min() < 0 or f.max() >= len(v):
        raise MeshCheckError(what, [f"not a solid mesh ({len(f)} triangles, indices "
                                    f"{f.min() if len(f) else '-'}..{f.max() if len(f) else '-'}"
                                    f" for {len(v)} vertices)"])
    v, f = compact(v, f)
    merged = not edge_topology(f).closed_and_consistent
    if merged:  # closed only once coincident corners are joined, e.g. STL
        v, f = merge_coincident(v, f)
    problems, proper = _degenerate_problems(v, f)
    problems += topology_problems(v, f[proper])
    size = size_problem(np.ptp(v, axis=0), scale)
    if size:
        problems.append(size)
    if problems:
        raise MeshCheckError(what, problems)
    v_m = v * scale
    vol = mesh_volume(v_m, f)
    box = float(np.prod(np.ptp(v_m, axis=0)))
    if abs(vol) <= 1e-6 * box:
        raise MeshCheckError(what, [f"degenerate: encloses no volume ({vol:.3g} m^3 in a "
                                    f"{box:.3g} m^3 bounding box)"])
    warnings: list[str] = []
    flipped = vol < 0.0
    if flipped:
        f = f[:, ::-1].copy()
        vol = -vol
        warnings.append("the mesh was inside-out (negative volume: triangles wound inwards); "
                        "every triangle was flipped")
    e = _directed_edges(f)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v_m), len(v_m)))
    shells = int(connected_components(graph, directed=False)[0])
    if shells > 1:
        warnings.append(f"{shells} separate closed shells; they are taken as one object")
    return CheckedMesh(v_m, f, vol, np.ptp(v_m, axis=0), flipped, merged, shells,
                       tuple(warnings))
