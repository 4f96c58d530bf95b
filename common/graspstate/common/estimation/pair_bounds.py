"""Lower bounds of link–piece signed distances for :mod:`.contacts` (its broad phase).

Frames and units as in :mod:`.contacts`: poses in the palm frame P, the object frame O, link
frames F; metres. Every bound here is a lower bound of the signed distance of a link (all its
shapes) and one convex object piece; :func:`~.contacts.contacts_from_gjk` only skips a pair
whose bound cannot beat the link's best distance so far, so no bound ever changes a result.

- :func:`piece_bounds`: link spheres against the object's sphere, then a box holding each near
  link against each piece's box (``broad_phase`` returns these pairs).
- :func:`reused_piece_bounds`: the last box bounds minus each link's motion since (relative to
  the object), recomputed once a link moved ``BOX_SLACK_M``.
- :func:`motion_bounds`: a pair's last coal distance minus the link's motion since.

The motion of a link between two poses in O moves none of its points by more than
``|dp| + |dR|_F * reach`` (``reach``: the largest distance of its vertices from its origin),
and a rigid motion of one body by at most ``e`` everywhere changes the signed distance of two
convex bodies (gap or penetration depth) by at most ``e``.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import coal
import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

SOLVER_TOL_M = 1e-9  # GJK and EPA convergence tolerance
BOUND_MARGIN_M = 1e-7  # a remembered distance is trusted to this (>> the solver tolerance)
BOX_SLACK_M = 5e-4  # the box bounds are recomputed once a link moved this far since (in O)


class PairTable(NamedTuple):
    """Broad- and narrow-phase data of one hand and one object, built once per thread.

    The reused coal transforms and result, and the remembered bounds, are scratch, hence one
    table per thread (a ``threading.local``), like the hand workspace. No
    ``coal.ComputeDistance`` functors: they keep solver state between calls, and their answers
    then depend (by ~1e-7 m in EPA) on the previous queries, which would make a replay differ
    from an in-process run (the remembered bounds never reach a result).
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
    link_reach_m: F64  # (L,) m, largest distance of a link's vertices from its origin
    # Per pair, its last coal query (scratch, for a lower bound only, never a result): the
    # signed distance (L, K) m (-inf before the first) and the link's pose in O then.
    last_d_m: F64
    last_R_OF: F64  # (L, K, 3, 3)
    last_p_OF: F64  # (L, K, 3) m
    # The box bounds (L, K) m of every link at the link poses in O (L, 3, 3), (L, 3) of their
    # last full computation (NaN before the first), reused while no link moved far since.
    box_bound_m: F64
    box_R_OF: F64
    box_p_OF: F64
    T_PS: tuple[coal.Transform3s, ...]  # (S,) reused: set per call
    T_PO: coal.Transform3s
    request: coal.DistanceRequest
    result: coal.DistanceResult


def distance_request() -> coal.DistanceRequest:
    request = coal.DistanceRequest()
    request.enable_signed_distance = True  # EPA inside penetration
    # Tighter than coal's 1e-6 m: EPA's error then stays well below the changes of d that the
    # EKF's Jacobians are checked against (and it costs no measurable time here).
    request.gjk_tolerance = request.epa_tolerance = SOLVER_TOL_M
    return request


_LOCAL = threading.local()
_TABLES_MAX = 16


def pair_table(hand: HandModel, obj: ObjectModel) -> PairTable:
    # Keyed by id(); the value holds the models so that an id cannot be reused while cached.
    tables = _LOCAL.__dict__.setdefault("tables", {})
    hit = tables.get((id(hand), id(obj)))
    if hit is not None:
        return hit[2]
    allv = np.concatenate([p.vertices_O for p in obj.pieces])
    center = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    link_shapes: list[tuple[int, ...]] = []
    shapes: list[object] = []
    X_FS: list[F64] = []
    for lk in hand.links:
        link_shapes.append(tuple(range(len(shapes), len(shapes) + len(lk.shapes))))
        shapes += lk.shapes
        X_FS += list(lk.X_FS)
    lo_O = np.array([p.vertices_O.min(axis=0) for p in obj.pieces])
    hi_O = np.array([p.vertices_O.max(axis=0) for p in obj.pieces])
    lo_F = np.array([np.concatenate(lk.vertices_F).min(axis=0) for lk in hand.links])
    hi_F = np.array([np.concatenate(lk.vertices_F).max(axis=0) for lk in hand.links])
    t = PairTable(
        np.array([lk.center_F for lk in hand.links]).reshape(-1, 3),
        np.array([lk.radius_m for lk in hand.links], dtype=float),
        0.5 * (lo_F + hi_F), 0.5 * (hi_F - lo_F),
        center, float(np.max(np.linalg.norm(allv - center, axis=1))),
        (0.5 * (lo_O + hi_O)).T[:, None, :].copy(), (0.5 * (hi_O - lo_O)).T[:, None, :].copy(),
        tuple(link_shapes),
        np.array([li for li, ss in enumerate(link_shapes) for _ in ss], dtype=np.int64),
        np.array(X_FS).reshape(-1, 4, 4),
        tuple(shapes), tuple(p.shape for p in obj.pieces),
        np.array([np.linalg.norm(np.concatenate(lk.vertices_F), axis=1).max()
                  for lk in hand.links]).reshape(-1),
        np.full((len(hand.links), len(obj.pieces)), -np.inf),
        np.zeros((len(hand.links), len(obj.pieces), 3, 3)),
        np.zeros((len(hand.links), len(obj.pieces), 3)),
        np.zeros((len(hand.links), len(obj.pieces))), np.zeros((len(hand.links), 3, 3)),
        np.full((len(hand.links), 3), np.nan),
        tuple(coal.Transform3s() for _ in shapes), coal.Transform3s(), distance_request(),
        coal.DistanceResult(),
    )
    if len(tables) >= _TABLES_MAX:
        tables.pop(next(iter(tables)))
    tables[(id(hand), id(obj))] = (hand, obj, t)
    return t


class Bounds(NamedTuple):
    near: I64  # (l,) links whose sphere is near the object's
    bound: F64  # (l, K) m, lower bound of each near link's signed distance to each piece
    R_OF: F64  # (l, 3, 3) the near links' orientations in O
    p_OF: F64  # (l, 3) m, their origins in O


def piece_bounds(t: PairTable, X_PF: F64, X_PO: F64, max_distance_m: float) -> Bounds:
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
        return Bounds(near, np.zeros((0, t.piece_center_O.shape[2])), R_OF[:0], p_OF[:0])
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
    return Bounds(near, bound, R_OF, p_OF)


def move_bound_m(reach_m: F64, R_OF: F64, p_OF: F64, R_ref: F64, p_ref: F64) -> F64:
    """Bound (m,) on how far any point of each link moved (in O) between two poses of it:
    ``|dp| + |dR|_F * reach``; NaN where a reference pose is NaN."""
    dp = p_OF - p_ref
    dR = (R_OF - R_ref).reshape(-1, 9)
    move = np.sqrt(np.einsum("ij,ij->i", dp, dp))
    move += np.sqrt(np.einsum("ij,ij->i", dR, dR)) * reach_m
    return move


def reused_piece_bounds(t: PairTable, X_PF: F64, X_PO: F64, max_distance_m: float) -> Bounds:
    """:func:`piece_bounds`, but from the last full computation minus each link's motion since
    while no link moved more than ``BOX_SLACK_M`` (a lower bound minus the motion is a lower
    bound, see :func:`motion_bounds`): at 1 kHz most steps skip the boxes."""
    R_OF = X_PO[:3, :3].T @ X_PF[:, :3, :3]  # (L, 3, 3)
    p_OF = (X_PF[:, :3, 3] - X_PO[:3, 3]) @ X_PO[:3, :3]  # (L, 3)
    move = move_bound_m(t.link_reach_m, R_OF, p_OF, t.box_R_OF, t.box_p_OF)
    if move.max() <= BOX_SLACK_M:  # False with NaN: never computed, or bad input
        bound = t.box_bound_m - move[:, None]
    else:
        full = piece_bounds(t, X_PF, X_PO, np.inf)  # every link: the sphere test passes all
        if full.near.size != len(t.link_shapes):  # NaN poses: nothing to remember
            return piece_bounds(t, X_PF, X_PO, max_distance_m)
        t.box_bound_m[:], t.box_R_OF[:], t.box_p_OF[:] = full.bound, full.R_OF, full.p_OF
        bound = full.bound
    near = np.flatnonzero(bound.min(axis=1) < max_distance_m)
    return Bounds(near, bound[near], R_OF[near], p_OF[near])


def motion_bounds(t: PairTable, b: Bounds, rows: I64, cols: I64) -> F64:
    """A second lower bound (m,) of the signed distance of the pairs (``near[rows]``, ``cols``):
    the pair's last coal distance minus how far any point of the link can have moved relative
    to the object since, ``|dp_OF| + |dR_OF|_F * reach``; ``-inf`` for a pair never queried.

    A rigid motion of one body that moves none of its points by more than ``e`` changes the
    signed distance of two convex shapes by at most ``e`` (gap and penetration depth alike), and
    ``|dR x| <= |dR|_F |x|``. ``BOUND_MARGIN_M`` covers the solver tolerance of the old distance.
    """
    links = b.near[rows]
    move = move_bound_m(t.link_reach_m[links], b.R_OF[rows], b.p_OF[rows],
                        t.last_R_OF[links, cols], t.last_p_OF[links, cols])
    return t.last_d_m[links, cols] - move - BOUND_MARGIN_M


def broad_phase(hand: HandModel, obj: ObjectModel, X_PF: F64, X_PO: ArrayLike,
                max_distance_m: float) -> tuple[I64, I64, F64]:
    """The link–piece pairs whose signed distance may be below ``max_distance_m``.

    ``X_PF`` (L, 4, 4) link poses, ``X_PO`` (4, 4) object pose, in P. Returns ``(link, piece,
    bound)`` (m,): ``bound`` is a lower bound of the pair's signed distance (m), from boxes
    holding the link and the piece (see :func:`~.contacts.contacts_from_gjk`). Only these pairs
    reach coal (re-exported by :mod:`.contacts`).
    """
    near, bound, _, _ = piece_bounds(pair_table(hand, obj), X_PF,
                                     np.asarray(X_PO, dtype=float), max_distance_m)
    li, pi = np.nonzero(bound < max_distance_m)
    return near[li], pi, bound[li, pi]


def remember_queries(t: PairTable, b: Bounds,
                     queried: list[tuple[int, int, int, float]]) -> None:
    """Store, for :func:`motion_bounds`, the distance and the link pose in O of the pairs just
    queried: ``queried`` holds (row of ``b``, link, piece, signed distance m) per pair."""
    last_d, last_R, last_p, R_OF, p_OF = t.last_d_m, t.last_R_OF, t.last_p_OF, b.R_OF, b.p_OF
    for row, li, k, d in queried:  # item by item: ~3x faster than fancy indexing at this size
        # a distance coal could not give (NaN, inf) must not hide the pair later: "unknown"
        last_d[li, k] = d if math.isfinite(d) else -math.inf
        last_R[li, k] = R_OF[row]
        last_p[li, k] = p_OF[row]
