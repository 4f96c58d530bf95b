"""The torque service's pure core: which candidates the measured torques make contacts.

No Zenoh here (the service wraps it); stateless. Sign conventions:
:mod:`graspstate.common.estimation.torque` (``tau = J^T lambda``, lambda the force the link
applies to the object; accepted when inside the friction cone around the inward normal and above
the force threshold).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import messages
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import ContactCandidates
from graspstate.common.estimation.torque import (
    TorqueConfig,
    TorqueContactResult,
    finger_chains,
    infer_torque_contacts,
    torque_contact_forces,
)
from graspstate.common.models.hand import HandModel
from graspstate.common.models.registry import hand_named

F64 = NDArray[np.float64]


class TorqueCore:
    """Torque contacts with the thresholds of ``config``; ``chains`` (from
    :func:`~graspstate.common.estimation.torque.finger_chains`) restricts the stage to the
    penetrating candidates plus the nearest other one per finger, as the estimator does
    (:meth:`for_hand` builds exactly the estimator's stage)."""

    def __init__(self, config: TorqueConfig | None = None,
                 chains: NDArray[np.int64] | None = None) -> None:
        self.config = config or TorqueConfig()
        self.chains = chains

    @classmethod
    def for_hand(cls, hand: HandModel, config: EkfConfig | None = None) -> TorqueCore:
        """The torque stage of the estimator with ``config`` (default :class:`EkfConfig`)."""
        return cls((config or EkfConfig()).torque_config(), finger_chains(hand))

    def _check(self, cands: ContactCandidates, tau_Nm: ArrayLike) -> F64:
        tau = np.asarray(tau_Nm, dtype=float)
        if tau.shape != (cands.nq,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"tau_Nm must be {cands.nq} finite values, got shape {tau.shape}")
        return tau

    def evaluate(self, cands: ContactCandidates, tau_Nm: ArrayLike) -> TorqueContactResult:
        """Forces (n, 3) N and the per-candidate tests over all ``cands`` (no per-finger
        selection) for the measured torques ``tau_Nm`` (nq,).

        Raises ``ValueError`` when ``tau_Nm`` is not nq finite values.
        """
        tau = self._check(cands, tau_Nm)
        c = self.config
        return torque_contact_forces(cands, tau, friction_angle_rad=c.friction_angle_rad,
                                     force_threshold_N=c.force_threshold_N, rcond=c.rcond)

    def infer(self, cands: ContactCandidates, tau_Nm: ArrayLike) -> tuple[ContactCandidates, F64]:
        """The accepted candidates and their forces (m, 3) N (force of the link on the object)."""
        accepted, forces = infer_torque_contacts(cands, self._check(cands, tau_Nm), self.chains,
                                                 self.config)
        return cands.select(accepted), forces[accepted]

    def to_message(self, accepted: ContactCandidates, forces_N: ArrayLike, hand: HandModel,
                   stamp_ns: int, seq: int) -> messages.TorqueContacts:
        """:class:`messages.TorqueContacts` of :meth:`infer`'s result (``force_N`` set)."""
        return messages.TorqueContacts(stamp_ns=stamp_ns, seq=seq,
                                       contacts=accepted.to_messages(hand, forces_N))

    def infer_message(self, contact_set: messages.ContactSet, tau_Nm: ArrayLike,
                      hand: HandModel, stamp_ns: int, seq: int) -> messages.TorqueContacts:
        """Message in, message out: the torque contacts among a kinematics ``ContactSet``."""
        cands = ContactCandidates.from_messages(contact_set.contacts, hand)
        accepted, forces = self.infer(cands, tau_Nm)
        return self.to_message(accepted, forces, hand, stamp_ns, seq)


class TorqueAnswers:
    """Answers :class:`~graspstate.common.messages.TorqueQuery`: the torque stage with the
    parameters the query carries, for the hand it names (the fusion that asks owns the
    parameters, so a distributed run decides exactly as the in-process estimator)."""

    def __init__(self) -> None:
        self._chains: dict[str, tuple[HandModel, NDArray[np.int64]]] = {}

    def _hand(self, hand_model: str) -> tuple[HandModel, NDArray[np.int64]]:
        if hand_model not in self._chains:
            try:
                hand = hand_named(hand_model)
            except (OSError, ValueError) as exc:
                raise ValueError(f"hand model {hand_model!r}: {exc}") from None
            self._chains[hand_model] = (hand, finger_chains(hand))
        return self._chains[hand_model]

    def answer(self, query: messages.TorqueQuery) -> messages.TorqueForces:
        """Accepted mask and forces over the queried candidates, stamped like the query."""
        hand, chains = self._hand(query.hand_model)
        if len(query.tau_Nm) != hand.nq:
            raise ValueError(f"tau_Nm has {len(query.tau_Nm)} values, hand {query.hand_model!r} "
                             f"has {hand.nq} joints")
        cands = ContactCandidates.from_arrays(query.candidates, hand)
        config = TorqueConfig(friction_angle_rad=query.friction_angle_rad,
                              force_threshold_N=query.force_threshold_N, rcond=query.rcond,
                              nearest_per_chain=query.nearest_per_chain,
                              touch_distance_m=query.touch_distance_m,
                              kinematic_first=query.kinematic_first)
        accepted, forces = infer_torque_contacts(cands, np.asarray(query.tau_Nm, dtype=float),
                                                 chains, config)
        return messages.TorqueForces(stamp_ns=query.stamp_ns, seq=query.seq,
                                     accepted=[bool(a) for a in accepted],
                                     forces_N=forces.ravel().tolist())
