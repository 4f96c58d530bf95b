"""Object models: mesh, render parts, cached convex pieces (coal shapes) and AprilTag definitions.

Frame ``O`` of an object: origin at the centre of the object's axis-aligned bounding box, z along
the long (symmetry) axis, x and y along the other principal directions (x the wider one). Metres.

Files (written by :mod:`graspstate.common.models.make_objects`, never recomputed here), under
``objects/<name>/``: ``mesh.obj`` (the whole object, watertight), ``parts/<part>.obj`` (render
parts, disjoint, together the whole), ``pieces/piece_NN.obj`` (coacd convex pieces, each the
outward-oriented hull of its vertices) and ``object.json`` (mass, friction, parts with colours,
piece files, tags, the coacd parameters used).

Where :meth:`ObjectModel.load` looks: a shipped name (:data:`OBJECT_NAMES`, under
:data:`OBJECTS_DIR`), else a path to an object folder, else a name under the user data dir
(:func:`user_objects_dir`: ``$GRASPSTATE_DATA/objects``, else ``$XDG_DATA_HOME/graspstate/objects``,
else ``~/.local/share/graspstate/objects``), where ``graspstate models add-object`` writes
(:mod:`graspstate.common.models.object_import`). An added object's ``object.json`` also has a
``source`` entry: the mesh file it came from, its scale and ``X_MO``, the pose of O in the mesh
file's frame M (in metres, i.e. the file's coordinates times the scale).

Tags (family tag36h11): ``size_m`` is the edge of the tag's black border square (libapriltag's
``tagsize``; the white quiet zone around it is 10/8 of that). Tag frame ``T``: origin at the tag
centre, x to the right and y downward as the printed tag is seen from the front, z into the
object (away from a viewer), as libapriltag's pose estimate. ``corners_O`` (4, 3) are in
libapriltag's detection order, in (x_T, y_T): (-s/2, +s/2), (+s/2, +s/2), (+s/2, -s/2),
(-s/2, -s/2). The tag plane lies on the object surface: on a flat face, or on the outer face of a
flat ``tag_patch`` part added over a curved body.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common.geometry import convex_from_points
from graspstate.common.resources import package_path

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

OBJECTS_DIR = package_path("graspstate.common.models", "objects")
OBJECT_NAMES: tuple[str, ...] = ("ketchup", "brush", "water", "shampoo", "pen")
DATA_ENV = "GRASPSTATE_DATA"  # user data root; objects go to $GRASPSTATE_DATA/objects/<name>


class ObjectModelError(ValueError):
    """A missing, corrupt or inconsistent object file; the message names the file."""


def user_objects_dir() -> Path:
    """The folder of the user's own objects: ``$GRASPSTATE_DATA/objects`` if that variable is
    set, else ``$XDG_DATA_HOME/graspstate/objects``, else ``~/.local/share/graspstate/objects``.
    Not checked for existence."""
    root = os.environ.get(DATA_ENV)
    if root:
        return Path(root).expanduser() / "objects"
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".local" / "share"
    return base / "graspstate" / "objects"


def object_dir(name_or_dir: str | Path) -> Path:
    """The folder of the object ``name_or_dir`` (not resolved, not checked to hold a model):

    1. a shipped name (:data:`OBJECT_NAMES`): its folder under :data:`OBJECTS_DIR`;
    2. a path (``Path``, or a string naming an existing folder): that folder;
    3. a plain name (no path separator) with a folder under :func:`user_objects_dir`: that one.

    Raises :class:`ObjectModelError` listing the places it looked when none applies.
    """
    if isinstance(name_or_dir, Path):
        return name_or_dir
    text = str(name_or_dir)
    if text in OBJECT_NAMES:
        return OBJECTS_DIR / text
    as_path = Path(text).expanduser()
    if as_path.is_dir():
        return as_path
    looked = [f"a shipped object ({', '.join(OBJECT_NAMES)})", f"a folder {as_path} (none)"]
    plain = text and "/" not in text and os.sep not in text and text not in (".", "..")
    if plain:
        user = user_objects_dir() / text
        if user.is_dir():
            return user
        looked.append(f"the user data dir: {user} (none; ${DATA_ENV} sets its root)")
    raise ObjectModelError(f"object {text!r} not found; looked for {'; '.join(looked)}. "
                           "Add one with `graspstate models add-object NAME --mesh FILE`")


def _frozen(a: ArrayLike, dtype: type) -> NDArray:
    out: NDArray = np.array(a, dtype=dtype)
    out.flags.writeable = False  # models are shared through the load cache
    return out


def read_obj(path: Path) -> tuple[F64, I64]:
    """Vertices (N, 3) and triangles (M, 3) (0-based) of an OBJ file; polygons are fanned.

    Raises :class:`ObjectModelError` naming ``path`` when it is missing, unparsable, has
    non-finite coordinates, no triangles, or face indices out of range.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ObjectModelError(f"{path}: cannot read ({e})") from e
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        tok = line.split()
        if not tok or tok[0] not in ("v", "f"):
            continue  # comments, normals, groups, materials: not needed for geometry
        try:
            if tok[0] == "v":
                if len(tok) < 4:
                    raise ValueError("a vertex needs 3 coordinates")
                verts.append([float(t) for t in tok[1:4]])
            else:
                idx = [int(t.split("/")[0]) for t in tok[1:]]
                if len(idx) < 3:
                    raise ValueError("a face needs 3 vertices")
                # OBJ indices are 1-based; negative ones count back from the last vertex so far.
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
        except ValueError as e:
            raise ObjectModelError(f"{path}:{lineno}: {e}: {line.strip()!r}") from e
    v = np.array(verts, dtype=float).reshape(-1, 3)
    f = np.array(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0 or len(v) < 4:
        raise ObjectModelError(f"{path}: no mesh ({len(v)} vertices, {len(f)} triangles)")
    if not np.all(np.isfinite(v)):
        raise ObjectModelError(f"{path}: non-finite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise ObjectModelError(f"{path}: face index out of range (have {len(v)} vertices)")
    return v, f


def mesh_volume(vertices: F64, faces: I64) -> float:
    """Enclosed volume (m^3) of a closed, outward-oriented triangle mesh (divergence theorem)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


@dataclass(frozen=True, eq=False)
class ObjectPart:
    """A render part: mesh in O (m), colour ``rgba`` (4,) in [0, 1], whether it is see-through."""

    name: str
    vertices: F64
    faces: I64
    rgba: F64
    transparent: bool
    file: Path


@dataclass(frozen=True, eq=False)
class ConvexPiece:
    """One convex piece: hull vertices (K, 3) and outward triangles in O, and its coal shape.

    ``plane_normals`` (M, 3) and ``plane_offsets`` (M,) are the face planes ``n . p = d`` of the
    hull (outward unit normals), used by :meth:`contains`.
    """

    vertices_O: F64
    faces: I64
    shape: coal.ConvexBase
    plane_normals: F64
    plane_offsets: F64
    file: Path

    @property
    def volume_m3(self) -> float:
        return mesh_volume(self.vertices_O, self.faces)

    def contains(self, p_O: ArrayLike, tol_m: float = 0.0) -> NDArray[np.bool_]:
        """Which points ``p_O`` (N, 3) lie inside the piece (within ``tol_m``): ``(N,)``."""
        p = np.atleast_2d(np.asarray(p_O, dtype=float))
        return np.all(p @ self.plane_normals.T - self.plane_offsets <= tol_m, axis=1)


@dataclass(frozen=True, eq=False)
class TagDefinition:
    """An AprilTag on the object: pose ``X_OT`` (4, 4) and corners ``corners_O`` (4, 3), m."""

    family: str
    tag_id: int
    size_m: float
    X_OT: F64
    corners_O: F64


def _piece(path: Path) -> ConvexPiece:
    v, f = read_obj(path)
    a, b, c = (v[f[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-12  # sliver triangles carry no plane
    n = n[keep] / norm[keep, None]
    d = np.einsum("ij,ij->i", n, a[keep])
    # A convex, outward-oriented hull has every vertex on the inner side of every face plane.
    if not keep.any() or np.max(v @ n.T - d) > 1e-6 or mesh_volume(v, f) <= 0.0:
        raise ObjectModelError(f"{path}: not an outward-oriented convex hull")
    try:
        shape = convex_from_points(v)
    except (ValueError, RuntimeError) as e:
        raise ObjectModelError(f"{path}: coal cannot build its hull ({e})") from e
    return ConvexPiece(_frozen(v, float), _frozen(f, np.int64), shape, _frozen(n, float),
                       _frozen(d, float), path)


def _tag(entry: dict[str, Any]) -> TagDefinition:
    X = np.array(entry["X_OT"], dtype=float)
    corners = np.array(entry["corners_O"], dtype=float)
    s = float(entry["size_m"])
    if X.shape != (4, 4) or corners.shape != (4, 3) or not 0.0 < s < 1.0:
        raise ValueError(f"tag {entry.get('tag_id')}: bad shapes or size")
    R = X[:3, :3]
    h = 0.5 * s
    expect = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]]) @ R.T + X[:3, 3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise ValueError(f"tag {entry['tag_id']}: X_OT is not a rigid transform")
    if not np.allclose(corners, expect, atol=1e-6):
        raise ValueError(f"tag {entry['tag_id']}: corners_O disagree with X_OT and size_m")
    return TagDefinition(str(entry["family"]), int(entry["tag_id"]), s, _frozen(X, float),
                         _frozen(corners, float))


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object in its frame O (see the module docstring); immutable and shared (cached)."""

    name: str
    directory: Path
    mesh_vertices: F64
    mesh_faces: I64
    parts: tuple[ObjectPart, ...]
    pieces: tuple[ConvexPiece, ...]
    mass_kg: float
    friction: float
    volume_m3: float
    radius_m: float
    tags: tuple[TagDefinition, ...]
    coacd_params: MappingProxyType[str, Any]
    # Added objects: where the mesh came from and ``X_MO`` (object.json ``source``); else empty.
    source: MappingProxyType[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def X_MO(self) -> F64 | None:
        """Pose (4, 4) of O in the frame M of the mesh file it was added from (metres: the
        file's coordinates times its scale), or None for a shipped object. A pose ``X_AM`` of
        the user's mesh frame gives ``X_AO = X_AM @ X_MO``."""
        X = self.source.get("X_MO")
        return None if X is None else np.array(X, dtype=float)

    @staticmethod
    def load(name_or_dir: str | Path) -> ObjectModel:
        """The model named or held by ``name_or_dir``: a shipped name, a path to an object
        folder, or the name of an object under the user data dir (:func:`object_dir` gives the
        order and the error listing where it looked).

        Loads are cached by resolved directory: loading twice returns the same instance.
        """
        return _load_dir(object_dir(name_or_dir).resolve())

    def tag(self, tag_id: int) -> TagDefinition:
        """The tag with ``tag_id``; KeyError if the object has none."""
        for t in self.tags:
            if t.tag_id == tag_id:
                return t
        raise KeyError(f"{self.name} has no tag {tag_id}")


def forget_loaded() -> None:
    """Empty the load cache (after an object folder was written or replaced in this process)."""
    _load_dir.cache_clear()


@lru_cache(maxsize=32)
def _load_dir(directory: Path) -> ObjectModel:
    meta = directory / "object.json"
    try:
        info = json.loads(meta.read_text())
    except (OSError, ValueError) as e:
        raise ObjectModelError(f"{meta}: cannot read object description ({e})") from e
    try:
        v, f = read_obj(directory / "mesh.obj")
        parts = []
        for p in info["parts"]:
            pv, pf = read_obj(directory / p["file"])
            rgba = np.array(p["rgba"], dtype=float)
            if rgba.shape != (4,):
                raise ValueError(f"part {p['name']}: rgba must have 4 entries")
            parts.append(ObjectPart(str(p["name"]), _frozen(pv, float), _frozen(pf, np.int64),
                                    _frozen(rgba, float), bool(p["transparent"]),
                                    directory / p["file"]))
        pieces = tuple(_piece(directory / name) for name in info["pieces"])
        tags = tuple(_tag(t) for t in info["tags"])
        mass, friction = float(info["mass_kg"]), float(info["friction"])
        if not parts or not pieces or mass <= 0.0 or friction < 0.0:
            raise ValueError("needs parts, pieces, a positive mass and a friction >= 0")
        return ObjectModel(
            name=str(info["name"]), directory=directory, mesh_vertices=_frozen(v, float),
            mesh_faces=_frozen(f, np.int64), parts=tuple(parts), pieces=pieces, mass_kg=mass,
            friction=friction, volume_m3=mesh_volume(v, f),
            radius_m=float(np.max(np.linalg.norm(v, axis=1))), tags=tags,
            coacd_params=MappingProxyType(dict(info.get("coacd", {}))),
            source=MappingProxyType(dict(info.get("source", {}))),
        )
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, ObjectModelError):
            raise
        raise ObjectModelError(f"{meta}: {type(e).__name__}: {e}") from e
