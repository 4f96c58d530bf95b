"""The kinematics service's pure core: contact candidates at a state, as arrays or a message.

No Zenoh here (the service wraps it). Stateless apart from the pinocchio workspace it owns: the
answer is a pure function of ``(X_PO, q_rad)`` (``q_rad`` already bias-corrected by the caller).
Conventions of the candidates: :mod:`graspstate.common.estimation.contacts`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.estimation.contacts import ContactCandidates, contacts_from_gjk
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
