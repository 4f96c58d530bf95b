"""Link–object contact candidates by coal GJK/EPA with a broad phase (paper Section III-A).

Frames and signs (see :mod:`graspstate.common.frames`): everything is expressed in the palm
frame P, lengths in m. For a link (frame F) and the object (frame O, given as convex pieces):

- ``c_o_P`` is the point of the object piece and ``c_f_P`` the point of the link that are nearest
  (separated) or the witness points of the penetration (overlapping): ``c_f - c_o`` is then the
  smallest displacement that resolves the collision, as in the paper.
- ``distance_m = d`` is signed: ``d > 0`` gap, ``d < 0`` penetration depth ``|d|``.
- ``normal_P = n`` is a unit vector from the object towards the link: the outward normal of the
  object surface at ``c_o``. In every case ``c_f - c_o = d * n``: separated, ``c_f`` lies
  ``d`` outside the object along ``+n``; penetrating, ``c_f`` lies ``|d|`` below the surface
  along ``-n`` (``c_f - c_o = -|d| * n``), and moving the link by ``|d|`` along ``+n`` just
  separates it. Moving the link along ``+n`` increases ``d``. Where ``|d| < 1e-9`` m the normal
  is coal's GJK/EPA normal (``DistanceResult.normal``, from shape 1 to shape 2, the object piece
  being shape 1), which stays defined when the points coincide.
- ``J`` (3, nq) is ``d c_f / d q``: the velocity of the point fixed on the link at ``c_f`` per
  joint rate, in P (pinocchio ``LOCAL_WORLD_ALIGNED``).

A link that touches the object in two places (two pieces, or two of its own shapes) gives one
candidate: the pair with the smallest signed distance.

Smoothness (what the EKF may linearise): ``d = n . (c_f - c_o)`` changes to first order as
``n . (J dq - G^T dx)``, the normal motion of the two points held fixed on their bodies; the
witness points themselves jump between features, so the tangential part of ``c_f - c_o`` has no
useful derivative. On tessellated rounded links ``d`` is smooth piecewise (facet changes).

Cost: vectorised bounds (link spheres against the object's sphere, then a box holding each
near link against each piece's box, in O) leave the near pairs; only those reach coal, lowest
bound first, and a pair whose bound cannot beat the link's best distance so far is skipped. Far
links cost no coal call. The GJK/EPA tolerance is 1e-9 m (coal's default 1e-6 m would show in
the finite-difference checks of the Jacobians).

The object twist ``(v, omega)`` in P (``v`` of the object origin) moves a point ``c`` fixed on the
object at ``c_dot = v + omega x (c - p_PO)``: :func:`grasp_matrix_rows` gives that map, ``G^T``
of the paper for hard-finger contacts (with the frames.py error state, the paper's W is I).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.geometry import transform3s
from graspstate.common.models.hand import HandModel, HandWorkspace
from graspstate.common.models.objects import ObjectModel

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_TINY_M = 1e-9  # below this |d| the points coincide and (c_f - c_o) / d says nothing
_SOLVER_TOL_M = 1e-9  # GJK and EPA convergence tolerance


def _frozen(a: ArrayLike, dtype: type) -> np.ndarray:
    out = np.asarray(a, dtype=dtype).view()  # a view: the caller's array stays writeable
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class ContactCandidates:
    """n link–object pairs at one state (arrays read-only; conventions in the module text).

    - ``link_index`` (n,) int: index into ``hand.links``.
    - ``piece_index`` (n,) int: the object piece giving the link's nearest point.
    - ``c_o_P``, ``c_f_P`` (n, 3) m: nearest (witness) points on the object and on the link.
    - ``normal_P`` (n, 3): unit outward object normal at ``c_o``, object -> link.
    - ``distance_m`` (n,) m: signed distance, < 0 penetration; ``c_f - c_o = d * normal``.
    - ``J`` (n, 3, nq): point Jacobian ``d c_f / d q`` of the link at ``c_f``, in P.
    """

    link_index: I64
    piece_index: I64
    c_o_P: F64
    c_f_P: F64
    normal_P: F64
    distance_m: F64
    J: F64

    def __post_init__(self) -> None:
        for f in fields(self):
            dtype = np.int64 if f.name.endswith("_index") else np.float64
            object.__setattr__(self, f.name, _frozen(getattr(self, f.name), dtype))
        n = self.link_index.shape[0]
        shapes = {"piece_index": (n,), "c_o_P": (n, 3), "c_f_P": (n, 3), "normal_P": (n, 3),
                  "distance_m": (n,)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"ContactCandidates.{name} has shape "
                                 f"{getattr(self, name).shape}, expected {shape}")
        if self.J.ndim != 3 or self.J.shape[:2] != (n, 3):
            raise ValueError(f"ContactCandidates.J has shape {self.J.shape}, expected ({n}, 3, nq)")

    @classmethod
    def empty(cls, nq: int) -> ContactCandidates:
        """No candidates, for a hand with ``nq`` joints."""
        z3 = np.zeros((0, 3))
        return cls(np.zeros(0, int), np.zeros(0, int), z3, z3, z3, np.zeros(0),
                   np.zeros((0, 3, nq)))

    def __len__(self) -> int:
        return int(self.link_index.shape[0])

    @property
    def nq(self) -> int:
        """Number of joints (columns of each J)."""
        return int(self.J.shape[2])

    def select(self, mask: ArrayLike) -> ContactCandidates:
        """The candidates picked by a boolean mask (n,) or an index array."""
        m = np.asarray(mask)
        return ContactCandidates(*(getattr(self, f.name)[m] for f in fields(self)))

    def stacked_jacobian(self) -> F64:
        """All J stacked: (3n, nq), rows ``3i:3i+3`` are candidate i."""
        return self.J.reshape(-1, self.nq)

    def to_messages(self, hand: HandModel,
                    forces_N: ArrayLike | None = None) -> list[messages.Contact]:
        """One :class:`messages.Contact` per candidate (J row-major, optional forces (n, 3) N)."""
        f = None if forces_N is None else np.asarray(forces_N, dtype=float).reshape(-1, 3)
        out = []
        for i in range(len(self)):
            out.append(messages.Contact(
                link=hand.links[int(self.link_index[i])].name,
                piece=int(self.piece_index[i]),
                c_o_P=self.c_o_P[i].tolist(),
                c_f_P=self.c_f_P[i].tolist(),
                normal_P=self.normal_P[i].tolist(),
                distance_m=float(self.distance_m[i]),
                jacobian=self.J[i].ravel().tolist(),
                force_N=None if f is None else f[i].tolist(),
            ))
        return out

    @classmethod
    def from_messages(cls, contacts: Sequence[messages.Contact], hand: HandModel,
                      ) -> ContactCandidates:
        """The inverse of :meth:`to_messages` (link names resolved in ``hand``; forces dropped).

        Raises ``ValueError`` for an unknown link or a Jacobian that is not 3 x ``hand.nq``.
        """
        n, nq = len(contacts), hand.nq
        if n == 0:
            return cls.empty(nq)
        try:
            links = [hand.link_index(c.link) for c in contacts]
        except KeyError as exc:
            raise ValueError(str(exc)) from None
        if any(len(c.jacobian) != 3 * nq for c in contacts):
            raise ValueError(f"a contact's jacobian is not 3 x nq = {3 * nq} values")
        return cls(
            np.array(links), np.array([c.piece for c in contacts]),
            np.array([c.c_o_P for c in contacts]), np.array([c.c_f_P for c in contacts]),
            np.array([c.normal_P for c in contacts]),
            np.array([c.distance_m for c in contacts]),
            np.array([c.jacobian for c in contacts]).reshape(n, 3, nq),
        )


class PairDistance(NamedTuple):
    """The nearest pair of one link and the object: piece, signed distance (m), ``c_o_P``,
    ``c_f_P``, ``normal_P`` (object -> link), all in P."""

    piece: int
    distance_m: float
    c_o_P: F64
    c_f_P: F64
    normal_P: F64


class _Table(NamedTuple):
    """Broad- and narrow-phase data of one hand and one object, built once per thread.

    The reused coal transforms and result are scratch, hence one table per thread (a
    ``threading.local``), like the hand workspace. No ``coal.ComputeDistance`` functors: they
    keep solver state between calls, and their answers then depend (by ~1e-7 m in EPA) on the
    previous queries, which would make a replay differ from an in-process run.
    """

    link_center_F: F64  # (L, 3) m, bounding sphere of each link
    link_radius_m: F64  # (L,)
    box_center_F: F64  # (L, 3) m, axis-aligned box of each link in its frame F
    box_half_F: F64  # (L, 3) m
    obj_center_O: F64  # (3,) m, centre of the object's bounding sphere
    obj_radius_m: float
    piece_center_O: F64  # (3, 1, K) m, axis-aligned box of each piece in O (axis first)
    piece_half_O: F64  # (3, 1, K) m
    link_shapes: tuple[tuple[int, ...], ...]  # per link, its indices into the flat shape list
    shape_link: I64  # (S,) the link of each shape
    X_FS: F64  # (S, 4, 4) every link shape's pose in its link frame
    shapes: tuple[coal.ConvexBase, ...]  # (S,) every link shape
    pieces: tuple[coal.ConvexBase, ...]  # (K,) every object piece
    T_PS: tuple[coal.Transform3s, ...]  # (S,) reused: set per call
    T_PO: coal.Transform3s
    request: coal.DistanceRequest
    result: coal.DistanceResult


def _request() -> coal.DistanceRequest:
    request = coal.DistanceRequest()
    request.enable_signed_distance = True  # EPA inside penetration
    # Tighter than coal's 1e-6 m: EPA's error then stays well below the changes of d that the
    # EKF's Jacobians are checked against (and it costs no measurable time here).
    request.gjk_tolerance = request.epa_tolerance = _SOLVER_TOL_M
    return request


_LOCAL = threading.local()
_TABLES_MAX = 16


def _table(hand: HandModel, obj: ObjectModel) -> _Table:
    # Keyed by id(); the value holds the models so that an id cannot be reused while cached.
    tables = _LOCAL.__dict__.setdefault("tables", {})
    hit = tables.get((id(hand), id(obj)))
    if hit is not None:
        return hit[2]
    allv = np.concatenate([p.vertices_O for p in obj.pieces])
    center = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    link_shapes, shapes, X_FS = [], [], []
    for lk in hand.links:
        link_shapes.append(tuple(range(len(shapes), len(shapes) + len(lk.shapes))))
        shapes += lk.shapes
        X_FS += list(lk.X_FS)
    lo_O = np.array([p.vertices_O.min(axis=0) for p in obj.pieces])
    hi_O = np.array([p.vertices_O.max(axis=0) for p in obj.pieces])
    lo_F = np.array([np.concatenate(lk.vertices_F).min(axis=0) for lk in hand.links])
    hi_F = np.array([np.concatenate(lk.vertices_F).max(axis=0) for lk in hand.links])
    t = _Table(
        np.array([lk.center_F for lk in hand.links]).reshape(-1, 3),
        np.array([lk.radius_m for lk in hand.links], dtype=float),
        0.5 * (lo_F + hi_F), 0.5 * (hi_F - lo_F),
        center, float(np.max(np.linalg.norm(allv - center, axis=1))),
        (0.5 * (lo_O + hi_O)).T[:, None, :].copy(), (0.5 * (hi_O - lo_O)).T[:, None, :].copy(),
        tuple(link_shapes),
        np.array([li for li, ss in enumerate(link_shapes) for _ in ss], dtype=np.int64),
        np.array(X_FS).reshape(-1, 4, 4),
        tuple(shapes), tuple(p.shape for p in obj.pieces),
        tuple(coal.Transform3s() for _ in shapes), coal.Transform3s(), _request(),
        coal.DistanceResult(),
    )
    if len(tables) >= _TABLES_MAX:
        tables.pop(next(iter(tables)))
    tables[(id(hand), id(obj))] = (hand, obj, t)
    return t


def _piece_bounds(t: _Table, X_PF: F64, X_PO: F64, max_distance_m: float) -> tuple[I64, F64]:
    """Links near the object and a lower bound (l, K) of their signed distance to each piece.

    (1) Link spheres against the object's sphere. (2) For the surviving links, a box in O that
    holds the link: the intersection of the box around its sphere and the box around its own
    box in F (as turned into O); its signed distance to every piece's box in O. Lower bounds of
    the pair's signed distance: each box holds its shape, and enlarging both shapes can only
    lower the signed distance.
    """
    R_OP = X_PO[:3, :3].T
    R_OF = R_OP @ X_PF[:, :3, :3]  # (L, 3, 3)
    p_OF = (X_PF[:, :3, 3] - X_PO[:3, 3]) @ X_PO[:3, :3]  # (L, 3)
    s_O = (R_OF @ t.link_center_F[:, :, None])[:, :, 0] + p_OF
    e = s_O - t.obj_center_O
    gap = np.sqrt(np.einsum("ij,ij->i", e, e)) - t.link_radius_m - t.obj_radius_m
    near = np.flatnonzero(gap < max_distance_m)
    if near.size == 0:
        return near, np.zeros((0, t.piece_center_O.shape[2]))
    if near.size < gap.size:
        R_OF, p_OF, s_O = R_OF[near], p_OF[near], s_O[near]
    r = t.link_radius_m[near, None]
    b_O = (R_OF @ t.box_center_F[near, :, None])[:, :, 0] + p_OF
    h_O = (np.abs(R_OF) @ t.box_half_F[near, :, None])[:, :, 0]
    lo, hi = np.maximum(s_O - r, b_O - h_O), np.minimum(s_O + r, b_O + h_O)
    # Box-box signed distance, axis first: (3, l, K) gaps per axis (> 0: apart along it).
    g = np.abs((0.5 * (lo + hi)).T[:, :, None] - t.piece_center_O)
    g -= (0.5 * (hi - lo)).T[:, :, None] + t.piece_half_O
    pos = np.maximum(g, 0.0)
    bound = np.sqrt(np.einsum("ilk,ilk->lk", pos, pos))
    bound += np.minimum(np.maximum(np.maximum(g[0], g[1]), g[2]), 0.0)
    return near, bound


def broad_phase(hand: HandModel, obj: ObjectModel, X_PF: F64, X_PO: ArrayLike,
                max_distance_m: float) -> tuple[I64, I64, F64]:
    """The link–piece pairs whose signed distance may be below ``max_distance_m``.

    ``X_PF`` (L, 4, 4) link poses, ``X_PO`` (4, 4) object pose, in P. Returns ``(link, piece,
    bound)`` (m,): ``bound`` is a lower bound of the pair's signed distance (m), from boxes
    holding the link and the piece (see :func:`contacts_from_gjk`). Only these pairs reach coal.
    """
    near, bound = _piece_bounds(_table(hand, obj), X_PF, np.asarray(X_PO, dtype=float),
                                max_distance_m)
    li, pi = np.nonzero(bound < max_distance_m)
    return near[li], pi, bound[li, pi]


def _normals(d: F64, c_o: F64, c_f: F64, coal_normal: F64) -> F64:
    """Unit normals (n, 3) object -> link: ``(c_f - c_o) / d`` (exact for both signs), coal's
    GJK/EPA normal where ``|d|`` is too small for that to mean anything."""
    tiny = np.abs(d) <= _TINY_M
    n = np.where(tiny[:, None], coal_normal, (c_f - c_o) / np.where(tiny, 1.0, d)[:, None])
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    ok = np.isfinite(norm) & (norm > 0.5)  # always, with coal 3; never hand out a NaN
    return np.where(ok, n / np.where(ok, norm, 1.0), [0.0, 0.0, 1.0])


def link_object_distance(hand: HandModel, link_index: int, X_PF: ArrayLike, obj: ObjectModel,
                         X_PO: ArrayLike, pieces: Sequence[int] | None = None,
                         ) -> PairDistance | None:
    """Nearest pair of one link (pose ``X_PF`` (4, 4)) and the object (``X_PO``) by brute force
    over every link shape and every piece (or only ``pieces``): no broad phase, no reused coal
    objects, the reference the fast path is tested against. ``None`` if nothing was compared."""
    link = hand.links[link_index]
    X_PF = np.asarray(X_PF, dtype=float)
    T_PO, request = transform3s(X_PO), _request()
    best: PairDistance | None = None
    for k in range(len(obj.pieces)) if pieces is None else pieces:
        for shape, X_FS in zip(link.shapes, link.X_FS, strict=True):
            res = coal.DistanceResult()
            d = coal.distance(obj.pieces[k].shape, T_PO, shape, transform3s(X_PF @ X_FS),
                              request, res)
            if best is None or d < best.distance_m:
                c_o, c_f = res.getNearestPoint1(), res.getNearestPoint2()
                n = _normals(np.array([d]), c_o[None], c_f[None], np.array(res.normal)[None])[0]
                best = PairDistance(int(k), d, c_o, c_f, n)
    return best


def contacts_from_gjk(hand: HandModel, ws: HandWorkspace, obj: ObjectModel, X_PO: ArrayLike,
                      q_rad: ArrayLike, *, max_distance_m: float = 0.01) -> ContactCandidates:
    """Contact candidates of every hand link with the object at joints ``q_rad`` (nq,) and object
    pose ``X_PO`` (4, 4) in P: per link the pair with the smallest signed distance, kept when
    ``d < max_distance_m`` (the torque stage's candidates; ``d < 0`` are kinematic contacts).

    Runs the forward kinematics into ``ws`` (so ``hand.point_jacobian(ws, ...)`` afterwards is at
    ``q_rad``). Conventions: module docstring.
    """
    t = _table(hand, obj)
    X_PF = hand.link_poses(q_rad, ws)
    X_PO = np.asarray(X_PO, dtype=float)
    near, bound = _piece_bounds(t, X_PF, X_PO, max_distance_m)
    if near.size == 0:
        return ContactCandidates.empty(hand.nq)
    t.T_PO.setTransform(X_PO[:3, :3], X_PO[:3, 3])
    X_PS = X_PF[t.shape_link] @ t.X_FS  # (S, 4, 4) every link shape in P, one product
    req, res = t.request, t.result
    rows, cols = np.nonzero(bound < max_distance_m)
    # Per link (rows ascending), its pieces by increasing bound; stop once a bound cannot beat
    # the link's best distance so far.
    order = np.lexsort((bound[rows, cols], rows))
    rows, cols, bds = rows[order].tolist(), cols[order].tolist(), bound[rows, cols][order].tolist()
    links: list[int] = []
    best_of_link: list[tuple[int, float, F64, F64, F64]] = []  # piece, d, c_o, c_f, coal normal
    j, n_pairs = 0, len(rows)
    while j < n_pairs:
        row = rows[j]
        li = int(near[row])
        shapes = t.link_shapes[li]
        for s in shapes:
            t.T_PS[s].setTransform(X_PS[s, :3, :3], X_PS[s, :3, 3])
        best_d, best = max_distance_m, None
        while j < n_pairs and rows[j] == row:
            k, b = cols[j], bds[j]
            j += 1
            if b >= best_d:
                continue  # and so are the link's remaining pairs: skip them
            for s in shapes:
                res.clear()  # coal keeps the smaller of the old and new result otherwise
                d = coal.distance(t.pieces[k], t.T_PO, t.shapes[s], t.T_PS[s], req, res)
                if d < best_d:
                    best_d, best = d, (k, d, res.getNearestPoint1(), res.getNearestPoint2(),
                                       np.array(res.normal))  # the normal is a view: copy
        if best is not None:
            links.append(li)
            best_of_link.append(best)
    if not links:
        return ContactCandidates.empty(hand.nq)
    pieces, d, c_o, c_f, coal_n = zip(*best_of_link, strict=True)
    d, c_o, c_f, n = np.array(d), np.array(c_o), np.array(c_f), np.array(coal_n)
    # coal's normal is already (c_f - c_o) / d, unit, for both signs; check that cheaply and take
    # the careful path only if not.
    if np.abs(np.einsum("ij,ij->i", n, n) - 1.0).max() > 1e-9:
        n = _normals(d, c_o, c_f, n)
    return ContactCandidates(
        np.array(links), np.array(pieces), c_o, c_f, n, d,
        # reshape: for a one-joint hand pinocchio/eigenpy hands back (3,), not (3, 1)
        np.array([hand.point_jacobian(ws, li, p) for li, p in zip(links, c_f, strict=True)]
                 ).reshape(len(links), 3, hand.nq),
    )


def grasp_matrix_rows(c_P: ArrayLike, p_PO: ArrayLike) -> F64:
    """``G^T`` (3n, 6) for hard-finger contacts at points ``c_P`` (n, 3) m fixed on the object
    whose origin is at ``p_PO`` (3,) m, both in P.

    Maps the object twist ``(v, omega)`` (v of the object origin, both in P) to the contact point
    velocities: ``c_dot_i = v + omega x (c_i - p_PO) = [I, -[c_i - p_PO]x] (v, omega)``. With the
    EKF's left pose error ``(dp, dtheta)`` (frames.retract) it is also ``d c_o / d delta``.
    """
    r = np.asarray(c_P, dtype=float).reshape(-1, 3) - np.asarray(p_PO, dtype=float)
    n = r.shape[0]
    G_T = np.zeros((n, 3, 6))
    G_T[:, [0, 1, 2], [0, 1, 2]] = 1.0
    # -[r]x: rows (0, rz, -ry), (-rz, 0, rx), (ry, -rx, 0)
    G_T[:, 0, 4], G_T[:, 0, 5] = r[:, 2], -r[:, 1]
    G_T[:, 1, 3], G_T[:, 1, 5] = -r[:, 2], r[:, 0]
    G_T[:, 2, 3], G_T[:, 2, 4] = r[:, 1], -r[:, 0]
    return G_T.reshape(3 * n, 6)
