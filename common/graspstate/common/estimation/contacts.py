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

Cost: vectorised lower bounds (link spheres against the object's sphere, then a box holding
each near link against each piece's box, in O) leave the near pairs; only those reach coal,
lowest bound first, and a pair whose bound cannot beat the link's best distance so far is
skipped. Far links cost no coal call. Two more lower bounds use the previous calls (per thread):
a pair's last coal distance minus how far the link moved relative to the object since, and the
last box bounds minus that motion (recomputed once a link moved 0.5 mm). At joint rate the
motion between calls is tiny, so about one coal query per candidate link remains. They only
skip pairs that cannot win, so the result is the same bit for bit as without them (as a fresh
thread computes it). The GJK/EPA tolerance is 1e-9 m (coal's default 1e-6 m would show in
the finite-difference checks of the Jacobians). With :class:`Keep` other than ``ALL`` a link is
also skipped when its lowest bound shows it can neither touch nor beat its finger's nearest so
far (links taken by their lowest bound), and no Jacobian is formed for it.

The object twist ``(v, omega)`` in P (``v`` of the object origin) moves a point ``c`` fixed on the
object at ``c_dot = v + omega x (c - p_PO)``: :func:`grasp_matrix_rows` gives that map, ``G^T``
of the paper for hard-finger contacts (with the frames.py error state, the paper's W is I).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.estimation.pair_bounds import (
    broad_phase,  # re-exported: part of this module's API
    distance_request,
    motion_bounds,
    pair_table,
    remember_queries,
    reused_piece_bounds,
)
from graspstate.common.geometry import transform3s
from graspstate.common.models.hand import HandModel, HandWorkspace
from graspstate.common.models.objects import ObjectModel

__all__ = ["ContactCandidates", "Keep", "PairDistance", "broad_phase", "contacts_from_gjk",
           "grasp_matrix_rows", "link_object_distance"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

_TINY_M = 1e-9  # below this |d| the points coincide and (c_f - c_o) / d says nothing


def _frozen(a: ArrayLike, dtype: type) -> np.ndarray:
    if type(a) is not np.ndarray or a.dtype != dtype:
        a = np.asarray(a, dtype=dtype)
    out = a.view()  # a view: the caller's array stays writeable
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
        for name, dtype in _FIELD_DTYPES:
            object.__setattr__(self, name, _frozen(getattr(self, name), dtype))
        n = self.link_index.shape[0]
        for name, shape in (("piece_index", (n,)), ("c_o_P", (n, 3)), ("c_f_P", (n, 3)),
                            ("normal_P", (n, 3)), ("distance_m", (n,))):
            if getattr(self, name).shape != shape:
                raise ValueError(f"ContactCandidates.{name} has shape "
                                 f"{getattr(self, name).shape}, expected {shape}")
        if self.J.ndim != 3 or self.J.shape[:2] != (n, 3):
            raise ValueError(f"ContactCandidates.J has shape {self.J.shape}, expected ({n}, 3, nq)")

    @classmethod
    def _trusted(cls, *arrays: np.ndarray) -> ContactCandidates:
        """From fresh arrays (made by the caller, shared with no one) of the right dtypes and
        shapes: no checks, no views, made read-only in place."""
        out = object.__new__(cls)
        for (name, _), a in zip(_FIELD_DTYPES, arrays, strict=True):
            a.setflags(write=False)
            object.__setattr__(out, name, a)
        return out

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
        if m.dtype == np.bool_ and m.shape == self.link_index.shape and m.all():
            return self  # immutable: nothing to copy
        if m.dtype != np.bool_ and m.size == 0:
            m = m.astype(np.int64)  # an empty list is a float array: index nothing
        # Indexing a validated instance keeps dtypes and row counts consistent: no checks.
        return ContactCandidates._trusted(*(getattr(self, name)[m] for name, _ in _FIELD_DTYPES))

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

    def to_arrays(self, hand: HandModel) -> messages.CandidateArrays:
        """The compact message form (every float64 carried exactly)."""
        return messages.CandidateArrays(
            nq=self.nq, links=[hand.links[int(i)].name for i in self.link_index],
            pieces=self.piece_index.tolist(), c_o_P=self.c_o_P.ravel().tolist(),
            c_f_P=self.c_f_P.ravel().tolist(), normal_P=self.normal_P.ravel().tolist(),
            distance_m=self.distance_m.tolist(), jacobian=self.J.ravel().tolist())

    @classmethod
    def from_arrays(cls, arrays: messages.CandidateArrays, hand: HandModel) -> ContactCandidates:
        """The inverse of :meth:`to_arrays`; ``ValueError`` for an unknown link or an ``nq``
        that is not the hand's."""
        if arrays.nq != hand.nq:
            raise ValueError(f"candidates for {arrays.nq} joints, the hand has {hand.nq}")
        n = len(arrays.links)
        try:
            links = [hand.link_index(name) for name in arrays.links]
        except KeyError as exc:
            raise ValueError(str(exc)) from None
        return cls._trusted(
            np.array(links, dtype=np.int64), np.array(arrays.pieces, dtype=np.int64),
            np.array(arrays.c_o_P, dtype=np.float64).reshape(n, 3),
            np.array(arrays.c_f_P, dtype=np.float64).reshape(n, 3),
            np.array(arrays.normal_P, dtype=np.float64).reshape(n, 3),
            np.array(arrays.distance_m, dtype=np.float64),
            np.array(arrays.jacobian, dtype=np.float64).reshape(n, 3, hand.nq))


_FIELD_DTYPES: tuple[tuple[str, type], ...] = tuple(
    (f.name, np.int64 if f.name.endswith("_index") else np.float64)
    for f in fields(ContactCandidates))


class PairDistance(NamedTuple):
    """The nearest pair of one link and the object: piece, signed distance (m), ``c_o_P``,
    ``c_f_P``, ``normal_P`` (object -> link), all in P."""

    piece: int
    distance_m: float
    c_o_P: F64
    c_f_P: F64
    normal_P: F64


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
    T_PO, request = transform3s(X_PO), distance_request()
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


class Keep(enum.Enum):
    """Which links :func:`contacts_from_gjk` returns, of those within ``max_distance_m``.

    - ``ALL``: every one (the paper's torque stage sees them all).
    - ``FINGER_NEAREST``: the touching ones (``d < touch_distance_m``) and, per finger, the
      nearest of the others (trunk links, finger -1, only when touching): what the estimator's
      torque stage sees (:func:`~graspstate.common.estimation.torque.torque_candidate_mask`).
    - ``TOUCHING``: the touching ones only: all that the modes without torques use.

    The links left out are not computed at all (no GJK where a lower bound shows that a link can
    neither touch nor be its finger's nearest, no Jacobian); the ones returned are bit for bit
    those of ``ALL``.
    """

    ALL = "all"
    FINGER_NEAREST = "finger_nearest"
    TOUCHING = "touching"


def _keepable_below(keep: Keep, link: int, finger_nearest: tuple[float, int] | None,
                    on_finger: bool, touch_distance_m: float, max_distance_m: float) -> float:
    """The distance below which ``keep`` keeps ``link``: ``max_distance_m`` for ``ALL`` and for
    the first link of a finger (``FINGER_NEAREST``); else the touch distance, or the distance
    ``(d, link)`` of the finger's nearest so far if larger (a lower link index wins a tie, as in
    the torque stage's stable sort: an equal distance gets through)."""
    if keep is Keep.ALL or (keep is Keep.FINGER_NEAREST and on_finger and finger_nearest is None):
        return max_distance_m
    below = touch_distance_m
    if keep is Keep.FINGER_NEAREST and finger_nearest is not None:
        d_near, link_near = finger_nearest
        below = max(below, d_near if link > link_near else math.nextafter(d_near, math.inf))
    return min(below, max_distance_m)


def contacts_from_gjk(hand: HandModel, ws: HandWorkspace, obj: ObjectModel, X_PO: ArrayLike,
                      q_rad: ArrayLike, *, max_distance_m: float = 0.01, keep: Keep = Keep.ALL,
                      fingers: I64 | None = None,
                      touch_distance_m: float = 0.0) -> ContactCandidates:
    """Contact candidates of the hand links with the object at joints ``q_rad`` (nq,) and object
    pose ``X_PO`` (4, 4) in P: per link the pair with the smallest signed distance, kept when
    ``d < max_distance_m`` and ``keep`` asks for it (:class:`Keep`; ``fingers`` (L,) the finger
    of each link, :func:`~graspstate.common.estimation.torque.finger_chains`, needed for
    ``FINGER_NEAREST``; ``d < touch_distance_m`` is touching). In link order. ``d < 0`` are
    kinematic contacts.

    Runs the forward kinematics into ``ws`` (so ``hand.point_jacobian(ws, ...)`` afterwards is at
    ``q_rad``). Conventions: module docstring.
    """
    if keep is Keep.FINGER_NEAREST and fingers is None:
        raise ValueError("contacts_from_gjk: Keep.FINGER_NEAREST needs the links' fingers")
    t = pair_table(hand, obj)
    X_PF = hand.link_poses(q_rad, ws)
    X_PO = np.asarray(X_PO, dtype=float)
    b = reused_piece_bounds(t, X_PF, X_PO, max_distance_m)
    rows, cols = np.nonzero(b.bound < max_distance_m)
    if rows.size == 0:
        return ContactCandidates.empty(hand.nq)
    bds = np.maximum(b.bound[rows, cols], motion_bounds(t, b, rows, cols))
    keep_rows = np.flatnonzero(bds < max_distance_m)
    # Per link (rows ascending), its pieces by increasing bound; stop once a bound cannot beat
    # the link's best distance so far.
    order = keep_rows[np.lexsort((bds[keep_rows], rows[keep_rows]))]
    rows_l = rows[order].tolist()
    links_of = b.near[rows[order]].tolist()
    cols_l, bds_l = cols[order].tolist(), bds[order].tolist()
    # Per link its run [start, end) of pairs; the links in link order (ALL), or by their lowest
    # bound (the others), so that a finger's nearest so far can rule out its farther links.
    runs: list[tuple[int, int]] = []
    for j, li in enumerate(links_of):
        if j == 0 or li != links_of[j - 1]:
            runs.append((j, j + 1))
        else:
            runs[-1] = (runs[-1][0], j + 1)
    if keep is not Keep.ALL:
        runs.sort(key=lambda run: bds_l[run[0]])
    finger_of = None if fingers is None else fingers.tolist()
    nearest: dict[int, tuple[float, int]] = {}  # finger -> (d, link) of its nearest non-touching
    t.T_PO.setTransform(X_PO[:3, :3], X_PO[:3, 3])
    X_PS = X_PF[t.shape_link] @ t.X_FS  # (S, 4, 4) every link shape in P, one product
    req, res = t.request, t.result
    best_of_link: dict[int, tuple[int, float, F64, F64, F64]] = {}  # link -> piece, d, c_o, c_f, n
    queried: list[tuple[int, int, int, float]] = []  # (row, link, piece, d) of each pair queried
    for j, end in runs:
        li = links_of[j]
        finger = -1 if finger_of is None else finger_of[li]
        best_d = _keepable_below(keep, li, nearest.get(finger) if finger >= 0 else None,
                                 finger >= 0, touch_distance_m, max_distance_m)
        if bds_l[j] >= best_d:
            continue
        shapes = t.link_shapes[li]
        for s in shapes:
            t.T_PS[s].setTransform(X_PS[s, :3, :3], X_PS[s, :3, 3])
        best = None
        for jj in range(j, end):
            if bds_l[jj] >= best_d:
                break  # and so are the link's remaining pairs (sorted by bound)
            k = cols_l[jj]
            d_pair = np.inf
            for s in shapes:
                res.clear()  # coal keeps the smaller of the old and new result otherwise
                d = coal.distance(t.pieces[k], t.T_PO, t.shapes[s], t.T_PS[s], req, res)
                d_pair = min(d_pair, d)
                if d < best_d:
                    best_d, best = d, (k, d, res.getNearestPoint1(), res.getNearestPoint2(),
                                       np.array(res.normal))  # the normal is a view: copy
            queried.append((rows_l[jj], li, k, d_pair))
        if best is None:
            continue
        best_of_link[li] = best
        if keep is Keep.FINGER_NEAREST and best[1] >= touch_distance_m and finger >= 0:
            old = nearest.get(finger)
            # the nearer wins; of equal distances the lower link index (as the torque stage's
            # stable sort picks)
            if old is None or (best[1], li) < old:
                if old is not None:
                    del best_of_link[old[1]]
                nearest[finger] = (best[1], li)
            else:
                del best_of_link[li]
    if queried:
        remember_queries(t, b, queried)
    if not best_of_link:
        return ContactCandidates.empty(hand.nq)
    links = sorted(best_of_link)
    pieces, dist, c_o_rows, c_f_rows, coal_n = zip(*(best_of_link[li] for li in links),
                                                   strict=True)
    d, c_o, c_f, n = np.array(dist), np.array(c_o_rows), np.array(c_f_rows), np.array(coal_n)
    # coal's normal is already (c_f - c_o) / d, unit, for both signs; check that cheaply and take
    # the careful path only for the rows where not (row by row: a link's normal does not depend
    # on which other links were returned, see Keep).
    bad = np.abs(np.einsum("ij,ij->i", n, n) - 1.0) > 1e-9
    if bad.any():
        n[bad] = _normals(d[bad], c_o[bad], c_f[bad], n[bad])
    link_index = np.array(links, dtype=np.int64)
    return ContactCandidates._trusted(link_index, np.array(pieces, dtype=np.int64), c_o, c_f, n,
                                      d, hand.point_jacobians(ws, link_index, c_f))


def grasp_matrix_rows(c_P: ArrayLike, p_PO: ArrayLike) -> F64:
    """``G^T`` (3n, 6) for hard-finger contacts at points ``c_P`` (n, 3) m fixed on the object
    whose origin is at ``p_PO`` (3,) m, both in P.

    Maps the object twist ``(v, omega)`` (v of the object origin, both in P) to the contact point
    velocities: ``c_dot_i = v + omega x (c_i - p_PO) = [I, -[c_i - p_PO]x] (v, omega)``. With the
    EKF's left pose error ``(dp, dtheta)`` (frames.retract) it is also ``d c_o / d delta``.
    """
    r = np.asarray(c_P, dtype=float).reshape(-1, 3) - np.asarray(p_PO, dtype=float)
    n = r.shape[0]
    G_T = np.zeros((n, 18))  # row-major (3, 6) per point; basic slices only (no index arrays)
    G_T[:, 0:15:7] = 1.0  # the identity block: entries (0, 0), (1, 1), (2, 2)
    # -[r]x: rows (0, rz, -ry), (-rz, 0, rx), (ry, -rx, 0) in columns 3..5
    G_T[:, 4], G_T[:, 11], G_T[:, 15] = r[:, 2], r[:, 0], r[:, 1]
    np.negative(r[:, 1], out=G_T[:, 5])
    np.negative(r[:, 2], out=G_T[:, 9])
    np.negative(r[:, 0], out=G_T[:, 16])
    return G_T.reshape(3 * n, 6)
