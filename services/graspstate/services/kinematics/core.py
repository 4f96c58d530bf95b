"""The kinematics service's pure core: contact candidates at a state, as arrays or a message.

No Zenoh here (the service wraps it). Stateless apart from the pinocchio workspaces it owns: the
answer is a pure function of ``(X_PO, q_rad)`` (``q_rad`` already bias-corrected by the caller)
and of the models, which a :class:`~graspstate.common.messages.ContactQuery` names.
Conventions of the candidates: :mod:`graspstate.common.estimation.contacts`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.estimation.contacts import ContactCandidates, Keep, contacts_from_gjk
from graspstate.common.estimation.torque import finger_chains
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.models.registry import hand_named, object_named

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
        self._fingers = finger_chains(hand)

    def candidates(self, X_PO: ArrayLike, q_rad: ArrayLike,
                   max_distance_m: float | None = None, keep: Keep = Keep.ALL,
                   touch_distance_m: float = 0.0) -> ContactCandidates:
        """Candidates at object pose ``X_PO`` (4, 4) in P and joints ``q_rad`` (nq,), within
        ``max_distance_m`` (default: the core's), those ``keep`` asks for (``d <
        touch_distance_m`` touching; :class:`~graspstate.common.estimation.contacts.Keep`).

        Raises ``ValueError`` for a non-finite or wrongly shaped input (nothing is computed).
        """
        X, q = _checked(X_PO, q_rad, self.hand.nq)
        bound = self.max_distance_m if max_distance_m is None else max_distance_m
        return contacts_from_gjk(self.hand, self._ws, self.obj, X, q, max_distance_m=bound,
                                 keep=keep, fingers=self._fingers,
                                 touch_distance_m=touch_distance_m)

    def contacts(self, X_PO: ArrayLike, q_rad: ArrayLike, stamp_ns: int,
                 seq: int) -> messages.ContactSet:
        """The :class:`messages.ContactSet` of :meth:`candidates`, stamped ``stamp_ns``."""
        cands = self.candidates(X_PO, q_rad)
        return messages.ContactSet(stamp_ns=stamp_ns, seq=seq,
                                   contacts=cands.to_messages(self.hand), nq=self.hand.nq)


class KinematicsAnswers:
    """Answers :class:`~graspstate.common.messages.ContactQuery` for any models it names (one
    :class:`KinematicsCore` per hand and object, made on first use)."""

    def __init__(self) -> None:
        self._cores: dict[tuple[str, str], KinematicsCore] = {}

    def core(self, hand_model: str, object_model: str) -> KinematicsCore:
        """The core of these models; ``ValueError`` naming the model that cannot be loaded."""
        key = (hand_model, object_model)
        if key not in self._cores:
            try:
                hand = hand_named(hand_model)
            except (OSError, ValueError) as exc:
                raise ValueError(f"hand model {hand_model!r}: {exc}") from None
            try:
                obj = object_named(object_model)
            except (OSError, ValueError) as exc:
                raise ValueError(f"object model {object_model!r}: {exc}") from None
            self._cores[key] = KinematicsCore(hand, obj)
        return self._cores[key]

    def answer(self, query: messages.ContactQuery) -> messages.CandidateSet:
        """The candidates the query asks for, stamped and numbered like it."""
        core = self.core(query.hand_model, query.object_model)
        cands = core.candidates(np.asarray(query.X_PO).reshape(4, 4), query.q_rad,
                                query.max_distance_m, Keep(query.keep), query.touch_distance_m)
        return messages.CandidateSet(stamp_ns=query.stamp_ns, seq=query.seq,
                                     candidates=cands.to_arrays(core.hand))
