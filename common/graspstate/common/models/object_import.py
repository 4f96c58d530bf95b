"""Your own object: put a checked mesh into frame O, decompose it with coacd (cached), and write
the object folder that :class:`~graspstate.common.models.objects.ObjectModel` loads.

The core of ``graspstate models add-object NAME --mesh FILE``: :func:`add_object` runs the three
steps (check: :mod:`~graspstate.common.models.mesh_check`, tags:
:mod:`~graspstate.common.models.object_tags`; decompose; write) and prints nothing (the command
shows them with :class:`graspstate.common.progress.Progress`; warnings go to the log). Needs
the ``dev`` extra (coacd; trimesh for ``.stl``/``.ply``).

Frames and units. ``M`` is the mesh file's frame with its coordinates multiplied by ``scale``
(metres; a file in mm takes ``scale = 0.001``). ``O`` is the project's object frame
(:mod:`graspstate.common.models.objects`): origin at the centre of the bounding box in O's axes,
z along the long axis, x the wider of the two others, right-handed. The axes (``axes``):

- ``"principal"`` (default): the principal axes of the solid (eigenvectors of its volume
  covariance), ordered by the mesh's extent along them (largest = z, next = x; extents within
  :data:`EXTENT_TIE_REL` (2 %) count as equal and the mesh's own axis order decides). Within a
  degenerate pair (a body of revolution: two equal eigenvalues) the first axis is the mesh axis
  that lies most in that plane, projected into it. Axes within :data:`SNAP_DEG` of a mesh axis
  become that mesh axis exactly (a mesh already in O keeps its frame: ``X_MO`` = identity for
  the shipped meshes). Signs: x and z each have their largest component along M positive;
  y = z x x.
- ``"mesh"``: the mesh's own axes, only permuted by the same extent order.

``X_MO`` (pose of O in M, metres) is recorded in ``object.json`` (``source``): a pose ``X_AM``
of the user's mesh frame gives ``X_AO = X_AM @ X_MO``, a file point ``p`` is
``p_O = X_OM (scale p)``.

Cache (:func:`default_cache_dir`: ``$XDG_CACHE_HOME/graspstate/coacd``, else
``~/.cache/graspstate/coacd``): the convex pieces in O, in ``<key>.npz`` (with a ``.json``
beside it saying what they came from), keyed by the SHA-256 of the mesh file's bytes, the
scale, the axes rule, the coacd parameters, coacd's version and :data:`CACHE_FORMAT`
(:func:`cache_key`). A second add-object of the same file with the same options reuses them; a
corrupt entry is recomputed. Deleting the folder is always safe.

Folder written (:func:`write_object_folder`, the format of
:mod:`graspstate.common.models.objects`): ``mesh.obj`` (whole object in O, metres),
``parts/body.obj`` (one render part, the whole mesh), ``pieces/piece_NN.obj``, ``object.json``
(mass, friction, tags, coacd parameters, ``source``). Default place: ``user_objects_dir()/NAME``
(``$GRASPSTATE_DATA/objects/NAME``), where ``ObjectModel.load(NAME)`` finds it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import tempfile
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.log import get_logger
from graspstate.common.models import objects
from graspstate.common.models.make_objects import (
    COACD_DEFAULTS,
    decompose,
    outward_hull,
    write_obj,
)
from graspstate.common.models.mesh_check import (
    CheckedMesh,
    ObjectImportError,
    check_mesh,
    read_mesh,
)
from graspstate.common.models.object_tags import TAG_FAMILY, read_tags
from graspstate.common.models.objects import OBJECT_NAMES, mesh_volume, user_objects_dir

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Pieces = list[tuple[F64, I64]]  # per convex piece: hull vertices (K, 3) in O (m), triangles
Step = Callable[[str], None]

_LOG = get_logger("models.object_import")

EXTENT_TIE_REL = 0.02  # extents this close (relative) are equal when ordering the axes
SNAP_DEG = 1.0  # principal axes this close to a mesh axis become that axis
DEGENERATE_EIG_REL = 1e-3  # eigenvalues closer than this (relative) span a degenerate plane
AXES = ("principal", "mesh")
DEFAULT_FRICTION = 0.5
DEFAULT_DENSITY_KG_M3 = 1000.0  # default mass = volume x this (water)
DEFAULT_RGBA = (0.62, 0.64, 0.68, 1.0)
CACHE_FORMAT = 1  # bump when the cached content or the frame rule changes
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class AddedObject:
    """What :func:`add_object` wrote: name, folder, ``X_MO`` (4, 4; m), piece count and their
    total volume (m^3), the mesh's volume (m^3) and extent in O (3,; m), mass (kg), friction,
    tag count, whether the cache served the pieces, the cache file, the seconds coacd took
    (0 on a cache hit) and the warnings."""

    name: str
    directory: Path
    X_MO: F64
    pieces: int
    pieces_volume_m3: float
    volume_m3: float
    extent_O_m: F64
    mass_kg: float
    friction: float
    tags: int
    cache_hit: bool
    cache_file: Path
    decompose_s: float
    warnings: tuple[str, ...]


# --- frame O --------------------------------------------------------------------------------

def volume_moments(vertices: F64, faces: I64) -> tuple[float, F64, F64]:
    """Volume (m^3), centroid (3,) and covariance (3, 3) of the solid enclosed by a closed,
    outward-wound mesh (signed tetrahedra from the centre of its vertices)."""
    o = vertices.mean(axis=0)
    a, b, c = (vertices[faces[:, k]] - o for k in range(3))
    vol_t = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    s = a + b + c
    vol = float(vol_t.sum())
    mean = (vol_t[:, None] * s).sum(axis=0) / 4.0 / vol
    second = (np.einsum("i,ij,ik->jk", vol_t, a, a) + np.einsum("i,ij,ik->jk", vol_t, b, b)
              + np.einsum("i,ij,ik->jk", vol_t, c, c) + np.einsum("i,ij,ik->jk", vol_t, s, s))
    second /= 20.0 * vol
    return vol, mean + o, second - np.outer(mean, mean)


def _principal_axes(vertices: F64, faces: I64) -> F64:
    """Columns: unit principal directions of the solid, degenerate planes resolved and axes
    snapped to the mesh axes (module docstring); not yet ordered or signed."""
    _, _, cov = volume_moments(vertices, faces)
    w, U = np.linalg.eigh(cov)
    scale = max(float(w.max()), 1e-30)
    close = [abs(w[i] - w[j]) <= DEGENERATE_EIG_REL * scale for i, j in ((0, 1), (1, 2))]
    eye = np.eye(3)
    if all(close):
        return eye
    if any(close):
        i, j = (0, 1) if close[0] else (1, 2)
        k = 3 - i - j
        n = U[:, k]  # the distinct axis; the plane is its complement
        proj = eye - np.outer(n, n)
        cand = proj @ eye
        a = cand[:, int(np.argmax(np.linalg.norm(cand, axis=0)))]
        a = a / np.linalg.norm(a)
        U = np.column_stack([a, np.cross(n, a), n])
    snapped = np.abs(U.T @ eye)  # |cos| between each axis and each mesh axis
    best = np.argmax(snapped, axis=1)
    if (len(set(best.tolist())) == 3
            and np.all(snapped[np.arange(3), best] >= math.cos(math.radians(SNAP_DEG)))):
        return eye[:, best]
    return U


def object_frame(vertices_M: F64, faces: I64, axes: str = "principal") -> F64:
    """``X_MO`` (4, 4): the pose of frame O in M (metres) for a checked mesh (module docstring:
    origin at the bounding-box centre in O's axes, z the long axis, x the wider other)."""
    if axes not in AXES:
        raise ObjectImportError(f"--axes must be one of {', '.join(AXES)}, got {axes!r}")
    U = np.eye(3) if axes == "mesh" else _principal_axes(vertices_M, faces)
    ext = np.ptp(vertices_M @ U, axis=0)
    # z: largest extent, x: next. Extents within EXTENT_TIE_REL count as equal, and then the
    # mesh's own axes decide (z before y before x for O's z; x before y for O's x), so that a
    # near-round section (or a mesh already in O) does not turn on a millimetre of difference.
    mesh_axis = np.argmax(np.abs(U), axis=0)
    near = ext >= (1.0 - EXTENT_TIE_REL) * ext.max()
    iz = max(np.flatnonzero(near), key=lambda i: (int(mesh_axis[i]), float(ext[i])))
    rest = [i for i in range(3) if i != iz]
    a, b = sorted(rest, key=lambda i: -float(ext[i]))
    ix = (min(rest, key=lambda i: int(mesh_axis[i]))
          if ext[b] >= (1.0 - EXTENT_TIE_REL) * ext[a] else a)
    z, x = U[:, iz].copy(), U[:, ix].copy()
    for axis in (z, x):
        if axis[int(np.argmax(np.abs(axis)))] < 0.0:
            axis *= -1.0
    R = np.column_stack([x, np.cross(z, x), z])
    p_O = vertices_M @ R
    centre = 0.5 * (p_O.min(axis=0) + p_O.max(axis=0))
    return fr.pose(R, R @ centre)


# --- coacd and its cache --------------------------------------------------------------------

def coacd_params(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The project's coacd parameters (``make_objects.COACD_DEFAULTS``) with ``overrides``;
    unknown keys or values of the wrong type raise :class:`ObjectImportError` naming the key."""
    params = dict(COACD_DEFAULTS)
    for k, val in (overrides or {}).items():
        if k not in params:
            raise ObjectImportError(f"coacd parameter {k!r} unknown; known: {', '.join(params)}")
        kind: type[Any] = type(params[k])  # bool, int, float or str
        try:
            if kind is bool:
                if isinstance(val, str):
                    if val.lower() not in ("true", "false", "1", "0"):
                        raise ValueError(val)
                    val = val.lower() in ("true", "1")
                params[k] = bool(val)
            else:
                params[k] = kind(val)
        except (TypeError, ValueError) as e:
            raise ObjectImportError(f"coacd parameter {k!r}: expected {kind.__name__}, got "
                                    f"{val!r}") from e
    return params


def parse_coacd_options(items: Sequence[str]) -> dict[str, str]:
    """``KEY=VALUE`` strings (``--coacd``) as a dict; :class:`ObjectImportError` for a bad one."""
    out: dict[str, str] = {}
    for item in items:
        k, sep, val = item.partition("=")
        if not sep or not k.strip():
            raise ObjectImportError(f"--coacd {item!r}: expected KEY=VALUE, e.g. threshold=0.03")
        out[k.strip()] = val.strip()
    return out


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/graspstate/coacd``, else ``~/.cache/graspstate/coacd``."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "graspstate" / "coacd"


def _coacd_version() -> str:
    try:
        return version("coacd")
    except PackageNotFoundError:
        return "unknown"


def cache_key(mesh_sha256: str, scale: float, axes: str, params: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of everything that determines the pieces (module docstring)."""
    blob = json.dumps({"format": CACHE_FORMAT, "mesh_sha256": mesh_sha256, "scale": repr(scale),
                       "axes": axes, "coacd": dict(sorted(params.items())),
                       "coacd_version": _coacd_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def decompose_pieces(vertices_O: F64, faces: I64, params: Mapping[str, Any]) -> Pieces:
    """coacd convex pieces of the mesh in O: per piece the outward hull of its vertices rounded
    to 1 µm (what the OBJ files store, so the stored faces are exactly convex). Pieces too thin
    for a hull (fewer than 4 points or flat) are left out."""
    from scipy.spatial import QhullError

    out: Pieces = []
    for pts in decompose(vertices_O, faces, dict(params)):
        try:
            hv, hf = outward_hull(np.round(pts, 6))
        except (QhullError, ValueError):
            continue
        if len(hv) >= 4 and mesh_volume(hv, hf) > 0.0:
            out.append((hv, np.asarray(hf, dtype=np.int64)))
    return out


def load_cached(path: Path) -> Pieces | None:
    """The pieces stored at ``path``, or None when it is missing or unreadable."""
    try:
        with np.load(path) as z:
            n = int(z["count"])
            pieces = [(np.asarray(z[f"v{k}"], float), np.asarray(z[f"f{k}"], np.int64))
                      for k in range(n)]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    if not pieces or any(v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3
                         or f.min() < 0 or f.max() >= len(v) for v, f in pieces):
        return None
    return pieces


def store_cached(path: Path, pieces: Pieces, meta: Mapping[str, Any]) -> None:
    """Write ``pieces`` to ``path`` atomically (and ``meta`` beside it, ``.json``, for people)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {"count": np.array(len(pieces))}
    for k, (v, f) in enumerate(pieces):
        arrays[f"v{k}"], arrays[f"f{k}"] = v, f
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    path.with_suffix(".json").write_text(json.dumps(dict(meta), indent=1) + "\n")


def pieces_cached(vertices_O: F64, faces: I64, params: Mapping[str, Any], key: str,
                  cache_dir: Path, meta: Mapping[str, Any] | None = None,
                  ) -> tuple[Pieces, bool, Path]:
    """The pieces from ``cache_dir/<key>.npz`` if there, else from coacd (then stored):
    (pieces, whether the cache served them, the cache file)."""
    path = cache_dir / f"{key}.npz"
    cached = load_cached(path)
    if cached is not None:
        return cached, True, path
    pieces = decompose_pieces(vertices_O, faces, params)
    if not pieces:
        raise ObjectImportError("coacd returned no convex piece with volume")
    store_cached(path, pieces, meta or {})
    return pieces, False, path




# --- writing --------------------------------------------------------------------------------

def _check_out(out: Path, force: bool) -> None:
    """Refuse an ``out`` that is a file, or a non-empty folder without ``force``, or (even with
    it) a non-empty folder that is not an object folder (no ``object.json``)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ObjectImportError(f"--out {out}: exists and is not a folder")
    if any(out.iterdir()):
        if not force:
            raise ObjectImportError(f"--out {out}: exists; --force replaces it")
        if not (out / "object.json").is_file():
            raise ObjectImportError(f"--out {out}: not an object folder (no object.json); "
                                    "will not replace it")


def write_object_folder(out: Path, info: dict[str, Any], vertices_O: F64, faces: I64,
                        pieces: Pieces, force: bool = False) -> Path:
    """Write ``mesh.obj``, ``parts/body.obj`` (the whole mesh), ``pieces/piece_NN.obj`` (all in
    O, metres) and ``object.json`` (``info`` with the part and piece lists filled in) into
    ``out``, atomically: built in a temporary folder beside it and renamed. An existing ``out``
    is replaced only with ``force`` and only if it is an object folder or empty."""
    out = Path(out)
    _check_out(out, force)
    name = info["name"]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        write_obj(tmp / "mesh.obj", vertices_O, faces, f"{name}: whole object, frame O, metres")
        write_obj(tmp / "parts" / "body.obj", vertices_O, faces, f"{name}: part body")
        names = []
        for k, (v, f) in enumerate(pieces):
            rel = f"pieces/piece_{k:02d}.obj"
            write_obj(tmp / rel, v, f, f"{name}: convex piece {k} (coacd)")
            names.append(rel)
        info = {**info, "parts": [{"name": "body", "file": "parts/body.obj",
                                   "rgba": list(DEFAULT_RGBA), "transparent": False}],
                "pieces": names}
        (tmp / "object.json").write_text(json.dumps(info, indent=1) + "\n")
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    objects.forget_loaded()  # a replaced folder must not be served from the load cache
    return out


def default_out(name: str) -> Path:
    """Where an added object goes without ``--out``: ``user_objects_dir() / name``."""
    return user_objects_dir() / name


def check_name(name: str) -> None:
    """A user object's name: letters, digits, ``_ . -``, not a shipped object's name (those
    come first when loading by name)."""
    if not NAME_RE.match(name):
        raise ObjectImportError(f"object name {name!r}: use letters, digits, '_', '.', '-' "
                                "(starting with a letter or digit)")
    if name in OBJECT_NAMES:
        raise ObjectImportError(f"object name {name!r} is a shipped object's; choose another")


def _object_info(name: str, mesh_path: Path, sha256: str, scale: float, axes: str,
                 checked: CheckedMesh, X_MO: F64, mass_kg: float, mass_given: bool,
                 friction: float, tags: list[dict[str, Any]],
                 params: Mapping[str, Any]) -> dict[str, Any]:
    """``object.json`` without the part and piece lists."""
    return {
        "name": name, "mass_kg": mass_kg, "friction": friction,
        "frame": "O: origin at the bounding-box centre, z along the long axis, metres",
        "tag_convention": ("size_m: edge of the black border square (libapriltag tagsize); "
                           "T: x right, y down as seen from the front, z into the object; "
                           "corners_O in libapriltag order (-s/2,+s/2),(+s/2,+s/2),(+s/2,-s/2),"
                           f"(-s/2,-s/2) in (x_T, y_T); family {TAG_FAMILY}"),
        "note": (f"added by graspstate models add-object from {mesh_path.name}"
                 + ("" if mass_given else
                    f"; mass from the volume at {DEFAULT_DENSITY_KG_M3:g} kg/m^3")),
        "tags": tags, "coacd": dict(params),
        "source": {
            "mesh_file": str(mesh_path.resolve()), "mesh_sha256": sha256, "scale": scale,
            "axes": axes, "flipped_inside_out": checked.flipped,
            "X_MO": np.round(X_MO, 12).tolist(),
            "convention": ("M: the mesh file's frame, coordinates x scale (metres); X_MO: pose "
                           "of O in M; p_O = X_OM (scale p_file); X_AO = X_AM X_MO"),
        },
    }


def add_object(name: str, mesh: Path | str, *, scale: float = 1.0, tags: Path | None = None,
               out: Path | None = None, mass_kg: float | None = None,
               friction: float = DEFAULT_FRICTION, axes: str = "principal",
               coacd: Mapping[str, Any] | None = None, force: bool = False,
               cache_dir: Path | None = None, step: Step | None = None) -> AddedObject:
    """Check ``mesh`` (file units x ``scale`` = metres), put it into O, read ``tags`` (YAML),
    decompose it (cached in ``cache_dir``, default :func:`default_cache_dir`) and write the
    object folder ``out`` (default :func:`default_out`). ``mass_kg`` defaults to the volume at
    :data:`DEFAULT_DENSITY_KG_M3`; ``coacd`` overrides ``make_objects.COACD_DEFAULTS``.
    ``step(detail)`` is called after each of the three steps (check, decompose, write).
    Raises :class:`ObjectImportError` (``mesh_check.MeshCheckError`` for the mesh) for any
    unusable input, before the slow decomposition where it can."""
    check_name(name)
    if not (math.isfinite(friction) and friction >= 0.0):
        raise ObjectImportError(f"--friction must be >= 0, got {friction:g}")
    if mass_kg is not None and not (math.isfinite(mass_kg) and mass_kg > 0.0):
        raise ObjectImportError(f"--mass must be > 0 kg, got {mass_kg:g}")
    if axes not in AXES:
        raise ObjectImportError(f"--axes must be one of {', '.join(AXES)}, got {axes!r}")
    params = coacd_params(coacd)
    out = Path(out) if out is not None else default_out(name)
    _check_out(out, force)  # fail before the slow part
    # (1) check
    raw = read_mesh(mesh)
    checked = check_mesh(raw.vertices, raw.faces, scale, what=str(raw.path))
    for w in checked.warnings:
        _LOG.warning("%s: %s", raw.path, w)
    X_MO = object_frame(checked.vertices_M, checked.faces, axes)
    v_O = fr.transform_points(fr.inverse(X_MO), checked.vertices_M)
    tag_entries = read_tags(Path(tags), X_MO, v_O, checked.faces) if tags is not None else []
    extent_O = np.ptp(v_O, axis=0)
    if step:
        step(f"checked: {len(checked.faces)} triangles, "
             f"{' x '.join(f'{e * 1e3:.0f}' for e in extent_O)} mm, {len(tag_entries)} tags")
    # (2) decompose
    key = cache_key(raw.sha256, scale, axes, params)
    meta = {"mesh_file": str(raw.path.resolve()), "mesh_sha256": raw.sha256, "scale": scale,
            "axes": axes, "coacd": params, "coacd_version": _coacd_version()}
    t0 = time.perf_counter()
    pieces, hit, cache_file = pieces_cached(v_O, checked.faces, params, key,
                                            cache_dir or default_cache_dir(), meta)
    decompose_s = 0.0 if hit else time.perf_counter() - t0
    _LOG.debug("%s: %d pieces, %s", raw.path, len(pieces),
               f"cache hit {cache_file}" if hit else f"coacd {decompose_s:.1f} s")
    if step:
        step(f"{len(pieces)} convex piece{'' if len(pieces) == 1 else 's'} "
             f"({'cached' if hit else f'coacd, {decompose_s:.1f} s'})")
    # (3) write
    mass = mass_kg if mass_kg is not None else round(checked.volume_m3 * DEFAULT_DENSITY_KG_M3, 4)
    info = _object_info(name, raw.path, raw.sha256, scale, axes, checked, X_MO, mass,
                        mass_kg is not None, friction, tag_entries, params)
    write_object_folder(out, info, v_O, checked.faces, pieces, force)
    if step:
        step(f"wrote {out}")
    return AddedObject(
        name=name, directory=out, X_MO=X_MO, pieces=len(pieces),
        pieces_volume_m3=float(sum(mesh_volume(v, f) for v, f in pieces)),
        volume_m3=checked.volume_m3, extent_O_m=extent_O, mass_kg=mass, friction=friction,
        tags=len(tag_entries), cache_hit=hit, cache_file=cache_file, decompose_s=decompose_s,
        warnings=checked.warnings)
