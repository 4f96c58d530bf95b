"""The AprilTags of a user's object, from a YAML file (``graspstate models add-object --tags``).

The file is a list, one mapping per tag (family tag36h11)::

    - id: 10                    # tag id, integer >= 0, unique on the object
      size_m: 0.025             # edge of the black border square, m (libapriltag's tagsize)
      frame: mesh               # frame of position_m and the orientation: mesh (M: the file's
                                # axes and origin, metres = file units x --scale) or O
      position_m: [0.0, 0.0325, 0.0]  # tag centre, m, on the surface (within 2 mm)
      normal: [0, 1, 0]         # outward surface normal at the tag (z_T = -normal) ...
      up: [0, 0, 1]             # ... and the printed tag's top edge direction (-y_T)
      # instead of normal + up, one of: rpy_deg: [r, p, y] (R = Rz Ry Rx, T in the frame)
      #                             or  quat_wxyz: [w, x, y, z]
      family: tag36h11          # optional; the only family supported

The tag frame T is the project's (:mod:`graspstate.common.models.objects`): origin at the tag
centre, x right and y down as the printed tag is seen from the front, z into the object. The
estimator's tag model is a flat square on the surface: put tags on flat faces. Errors
(:class:`~graspstate.common.models.mesh_check.ObjectImportError`) name the file, the entry and
the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.models.mesh_check import ObjectImportError

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

TAG_FAMILY = "tag36h11"
TAG_SURFACE_TOL_M = 0.002  # a tag centre at most this far from the surface
TAG_KEYS = ("id", "size_m", "frame", "position_m", "normal", "up", "rpy_deg", "quat_wxyz",
            "family")


def _fmt(p: F64) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in p) + ")"


def tag_corners(X_OT: F64, size_m: float) -> F64:
    """Corners (4, 3) in O of a tag of edge ``size_m`` at ``X_OT``, in libapriltag's order:
    (-s/2, +s/2), (+s/2, +s/2), (+s/2, -s/2), (-s/2, -s/2) in (x_T, y_T)."""
    h = 0.5 * size_m
    c_T = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    out: F64 = c_T @ X_OT[:3, :3].T + X_OT[:3, 3]
    return out


def _vector(entry: Mapping[str, Any], key: str, n: int, where: str) -> F64:
    val = entry[key]
    try:
        arr = np.array(val, dtype=float)
    except (TypeError, ValueError) as e:
        raise ObjectImportError(f"{where}: `{key}` must be a list of {n} numbers, "
                                f"got {val!r}") from e
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ObjectImportError(f"{where}: `{key}` must be a list of {n} finite numbers, "
                                f"got {val!r}")
    return arr


def tag_rotation(entry: Mapping[str, Any], where: str) -> F64:
    """``R`` (3, 3) of the tag frame T in the entry's frame, from ``normal`` + ``up``,
    ``rpy_deg`` or ``quat_wxyz`` (exactly one way)."""
    ways = [k for k in ("normal", "rpy_deg", "quat_wxyz") if k in entry]
    if "up" in entry and "normal" not in entry:
        raise ObjectImportError(f"{where}: `up` needs `normal`")
    if len(ways) != 1:
        raise ObjectImportError(f"{where}: give the orientation one way: `normal` with `up`, "
                                f"`rpy_deg` or `quat_wxyz` (got {', '.join(ways) or 'none'})")
    if ways[0] == "rpy_deg":
        return fr.matrix_from_rpy(np.radians(_vector(entry, "rpy_deg", 3, where)))
    if ways[0] == "quat_wxyz":
        q = _vector(entry, "quat_wxyz", 4, where)
        if np.linalg.norm(q) < 1e-9:
            raise ObjectImportError(f"{where}: `quat_wxyz` is zero")
        return fr.matrix_from_quat_wxyz(q)
    if "up" not in entry:
        raise ObjectImportError(f"{where}: `normal` needs `up` (the printed tag's top edge)")
    n, up = _vector(entry, "normal", 3, where), _vector(entry, "up", 3, where)
    if np.linalg.norm(n) < 1e-9:
        raise ObjectImportError(f"{where}: `normal` is zero")
    n = n / np.linalg.norm(n)
    y_t = -(up - (up @ n) * n)
    if np.linalg.norm(y_t) < 1e-6 * max(float(np.linalg.norm(up)), 1e-12):
        raise ObjectImportError(f"{where}: `up` is parallel to `normal` (or zero)")
    y_t /= np.linalg.norm(y_t)
    z_t = -n
    return np.column_stack([np.cross(y_t, z_t), y_t, z_t])


def closest_on_triangles(p: F64, tri: NDArray[np.float64]) -> tuple[F64, int]:
    """The closest point to ``p`` (3,) on triangles ``tri`` (M, 3, 3) and its triangle's index
    (Ericson, Real-Time Collision Detection, 5.1.5, vectorised over the triangles)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v_in, w_in = vb / den, vc / den
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = a + v_in[:, None] * ab + w_in[:, None] * ac  # interior
    cases = [  # later rows win: Ericson's early exits (A, B, AB, C, AC, BC) in reverse
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b + t_bc[:, None] * (c - b)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + t_ac[:, None] * ac),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + t_ab[:, None] * ab),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d1 <= 0) & (d2 <= 0), a),
    ]
    for mask, q in cases:
        out = np.where(mask[:, None], q, out)
    dist = np.linalg.norm(out - p, axis=1)
    i = int(np.nanargmin(dist))
    return out[i], i


def read_tags(path: Path, X_MO: F64, vertices_O: F64, faces: I64) -> list[dict[str, Any]]:
    """The tags of the YAML file ``path`` (module docstring) as ``object.json`` entries (in O),
    checked: keys and types, unique ids, a rigid pose, the centre within
    :data:`TAG_SURFACE_TOL_M` of the surface and z_T pointing into the object."""
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        detail = " ".join(str(e).split())  # YAML errors span lines; one line here
        raise ObjectImportError(f"{path}: cannot read tags ({detail})") from e
    if doc is None:
        return []
    if not isinstance(doc, list):
        raise ObjectImportError(f"{path}: expected a list of tags (`- id: ...`), got "
                                f"{type(doc).__name__}")
    X_OM = fr.inverse(X_MO)
    tri = vertices_O[faces]
    n_tri = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out: list[dict[str, Any]] = []
    seen: set[int] = set()
    for i, entry in enumerate(doc):
        where = f"{path}: tag entry {i}"
        if not isinstance(entry, dict):
            raise ObjectImportError(f"{where}: expected a mapping (id, size_m, frame, ...), got "
                                    f"{entry!r}")
        if "id" in entry:
            where += f" (id {entry['id']!r})"
        unknown = sorted(set(map(str, entry)) - set(TAG_KEYS))
        if unknown:
            listed = ", ".join(f"`{k}`" for k in unknown)
            raise ObjectImportError(f"{where}: unknown key(s) {listed}; "
                                    f"known: {', '.join(TAG_KEYS)}")
        for key in ("id", "size_m", "frame", "position_m"):
            if key not in entry:
                raise ObjectImportError(f"{where}: missing key `{key}`")
        tag_id = entry["id"]
        if isinstance(tag_id, bool) or not isinstance(tag_id, int) or tag_id < 0:
            raise ObjectImportError(f"{where}: `id` must be an integer >= 0, got {tag_id!r}")
        if tag_id in seen:
            raise ObjectImportError(f"{where}: `id` {tag_id} appears twice")
        seen.add(tag_id)
        size = entry["size_m"]
        if isinstance(size, bool) or not isinstance(size, int | float) or not 0.0 < size < 1.0:
            raise ObjectImportError(f"{where}: `size_m` must be a number in (0, 1) m, got {size!r}")
        family = entry.get("family", TAG_FAMILY)
        if family != TAG_FAMILY:
            raise ObjectImportError(f"{where}: `family` must be {TAG_FAMILY}, got {family!r}")
        frame = entry["frame"]
        if frame not in ("mesh", "O"):
            raise ObjectImportError(f"{where}: `frame` must be `mesh` or `O`, got {frame!r}")
        X_FT = fr.pose(tag_rotation(entry, where), _vector(entry, "position_m", 3, where))
        X_OT = X_OM @ X_FT if frame == "mesh" else X_FT
        c = X_OT[:3, 3]
        q, k = closest_on_triangles(c, tri)
        gap = float(np.linalg.norm(q - c))
        if gap > TAG_SURFACE_TOL_M:
            raise ObjectImportError(
                f"{where}: `position_m` is {gap * 1e3:.1f} mm from the surface (at most "
                f"{TAG_SURFACE_TOL_M * 1e3:g} mm); in O it is {_fmt(c)} m, the nearest surface "
                f"point {_fmt(q)} m (frame {frame}; `mesh` positions are in metres along the "
                "mesh file's axes, i.e. file units x --scale)")
        outward = n_tri[k] / max(float(np.linalg.norm(n_tri[k])), 1e-30)
        if float(X_OT[:3, 2] @ outward) >= 0.0:
            raise ObjectImportError(f"{where}: the tag's z axis points out of the object (z_T must "
                                    "point into it; `normal` is the outward normal)")
        out.append({"family": TAG_FAMILY, "tag_id": int(tag_id), "size_m": float(size),
                    "X_OT": np.round(X_OT, 9).tolist(),
                    "corners_O": np.round(tag_corners(X_OT, float(size)), 9).tolist()})
    return out


