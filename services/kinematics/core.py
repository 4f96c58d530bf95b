"""The kinematics service's pure core: contact candidates at a state, as arrays or a message.

No Zenoh here (the service wraps it). Stateless apart from the pinocchio workspace it owns: the
answer is a pure function of ``(X_PO, q_rad)`` (``q_rad`` already bias-corrected by the caller).
Conventions of the candidates: :mod:`graspstate.common.estimation.contacts`.

:func:`bench_contacts` times :func:`contacts_from_gjk` at a grasp-like state (``graspstate bench``).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.estimation.contacts import (
    ContactCandidates,
    broad_phase,
    contacts_from_gjk,
)
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel

F64 = NDArray[np.float64]


def _checked(X_PO: ArrayLike, q_rad: ArrayLike, nq: int) -> tuple[F64, F64]:
    X = np.asarray(X_PO, dtype=float)
    q = np.asarray(q_rad, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise ValueError(f"X_PO must be a finite 4x4 pose, got shape {X.shape}")
    R = X[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0:
        raise ValueError("X_PO: the rotation part is not a rotation")
    if q.shape != (nq,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_rad must be {nq} finite joint values, got shape {q.shape}")
    return X, q


class KinematicsCore:
    """Contact candidates of ``hand`` with ``obj``; owns one hand workspace (not thread-safe)."""

    def __init__(self, hand: HandModel, obj: ObjectModel, *, max_distance_m: float = 0.01) -> None:
        self.hand = hand
        self.obj = obj
        self.max_distance_m = float(max_distance_m)
        self._ws = hand.new_workspace()

    def candidates(self, X_PO: ArrayLike, q_rad: ArrayLike) -> ContactCandidates:
        """Candidates at object pose ``X_PO`` (4, 4) in P and joints ``q_rad`` (nq,).

        Raises ``ValueError`` for a non-finite or wrongly shaped input (nothing is computed).
        """
        X, q = _checked(X_PO, q_rad, self.hand.nq)
        return contacts_from_gjk(self.hand, self._ws, self.obj, X, q,
                                 max_distance_m=self.max_distance_m)

    def contacts(self, X_PO: ArrayLike, q_rad: ArrayLike, stamp_ns: int,
                 seq: int) -> messages.ContactSet:
        """The :class:`messages.ContactSet` of :meth:`candidates`, stamped ``stamp_ns``."""
        cands = self.candidates(X_PO, q_rad)
        return messages.ContactSet(stamp_ns=stamp_ns, seq=seq,
                                   contacts=cands.to_messages(self.hand), nq=self.hand.nq)


def grasp_like_state(hand: HandModel, obj: ObjectModel, *, max_distance_m: float = 0.01,
                     ) -> tuple[F64, F64]:
    """A ``(q_rad, X_PO)`` where several links touch the object, for any hand and object.

    Joints at 20, 35 or 50 % of their range (0 where unbounded); the object (not rotated) on a
    1 cm grid around the centroid of the link spheres. Picks the state with the most links
    penetrating less than 5 mm, minus those penetrating deeper (ties: the most candidates).
    """
    lo, hi = np.asarray(hand.q_lower), np.asarray(hand.q_upper)
    bounded = np.isfinite(lo) & np.isfinite(hi)
    ws = hand.new_workspace()
    best: tuple[tuple[int, int, int], F64, F64] | None = None
    for frac in (0.2, 0.35, 0.5):
        q = np.where(bounded, lo + frac * (hi - lo), 0.0)
        X_PF = hand.link_poses(q, ws)
        centers = X_PF[:, :3, 3] + np.einsum("lij,lj->li", X_PF[:, :3, :3],
                                             [lk.center_F for lk in hand.links])
        for offset in np.ndindex(7, 7, 7):
            X = np.eye(4)
            X[:3, 3] = centers.mean(axis=0) + 0.01 * (np.array(offset) - 3)
            if broad_phase(hand, obj, X_PF, X, max_distance_m)[0].size == 0:
                continue
            d = contacts_from_gjk(hand, ws, obj, X, q, max_distance_m=max_distance_m).distance_m
            good, deep = int(np.sum((d < 0.0) & (d > -0.005))), int(np.sum(d <= -0.005))
            score = (good - deep, good, d.size)
            if best is None or score > best[0]:
                best = (score, q, X)
    if best is None:
        raise ValueError(f"no grasp-like state found for {hand.name} and {obj.name}")
    return best[1], best[2]


def _stats_us(samples_ns: list[int]) -> tuple[float, float]:
    a = np.asarray(samples_ns, dtype=float) * 1e-3
    return float(np.median(a)), float(np.percentile(a, 99))


def bench_contacts(hand: HandModel, obj: ObjectModel, n: int = 2000, *,
                   q_rad: ArrayLike | None = None, X_PO: ArrayLike | None = None,
                   max_distance_m: float = 0.01) -> dict[str, float | int | str]:
    """Median and p99 (us) of :func:`contacts_from_gjk` over ``n`` calls at a grasp-like state
    (:func:`grasp_like_state` unless ``q_rad`` and ``X_PO`` are given), and, for comparison, with
    the object 1 m away (no near pair: the cost of the kinematics and the broad phase alone)."""
    if q_rad is None or X_PO is None:
        q, X = grasp_like_state(hand, obj, max_distance_m=max_distance_m)
    else:
        q, X = np.asarray(q_rad, dtype=float), np.asarray(X_PO, dtype=float)
    ws = hand.new_workspace()
    X_far = X.copy()
    X_far[:3, 3] += [1.0, 0.0, 0.0]
    out: dict[str, float | int | str] = {"hand": hand.name, "object": obj.name,
                                         "pieces": len(obj.pieces), "links": len(hand.links),
                                         "all_pairs": sum(len(lk.shapes) for lk in hand.links)
                                         * len(obj.pieces), "nq": hand.nq, "calls": n}
    for label, pose in (("", X), ("far_", X_far)):
        cands = contacts_from_gjk(hand, ws, obj, pose, q, max_distance_m=max_distance_m)
        pairs, _, _ = broad_phase(hand, obj, hand.link_poses(q, ws), pose, max_distance_m)
        samples = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            contacts_from_gjk(hand, ws, obj, pose, q, max_distance_m=max_distance_m)
            samples.append(time.perf_counter_ns() - t0)
        med, p99 = _stats_us(samples)
        out |= {f"{label}median_us": med, f"{label}p99_us": p99,
                f"{label}near_pairs": int(pairs.size), f"{label}candidates": len(cands),
                f"{label}contacts": int(np.sum(cands.distance_m < 0.0))}
    return out
