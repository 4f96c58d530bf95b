"""Where the estimator's contacts come from: computed in-process, or asked of other processes.

:class:`~graspstate.common.estimation.estimator.GraspEKF` needs two answers per fusion step (and
per IEKF iteration): the contact candidates at a state (GJK/EPA, the kinematics stage) and which
of them the measured torques make contacts (the torque stage). :class:`ContactSource` is that
interface; :class:`LocalContacts` computes both in-process (offline evaluation, benchmarks), and
the fusion service passes one that queries the kinematics and torque services over Zenoh
(``graspstate.services.fusion.remote_contacts``). Both answers are pure functions of their
arguments, so a remote source gives the in-process estimate bit for bit.

Conventions: ``X_PO`` (4, 4) object pose in the palm frame P; ``q_rad`` (nq,) bias-corrected
joints, rad; ``tau_Nm`` (nq,) measured torques, N m; the candidates' conventions in
:mod:`graspstate.common.estimation.contacts`, the torque stage's in
:mod:`graspstate.common.estimation.torque`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from graspstate.common.estimation.contacts import ContactCandidates, Keep, contacts_from_gjk
from graspstate.common.estimation.torque import (
    TorqueConfig,
    finger_chains,
    infer_torque_contacts,
)
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


class ContactSourceError(RuntimeError):
    """A source could not answer (e.g. the kinematics service did not reply in time); the
    estimator leaves its state as it was before the step."""


class ContactSource(Protocol):
    """The two stages the estimator asks for contacts."""

    def candidates(self, X_PO: F64, q_rad: F64, max_distance_m: float, keep: Keep = Keep.ALL,
                   touch_distance_m: float = 0.0) -> ContactCandidates:
        """Link-object pairs within ``max_distance_m`` (m) at ``X_PO`` and joints ``q_rad``, those
        ``keep`` asks for (``d < touch_distance_m`` touching; :class:`~.contacts.Keep`)."""
        ...

    def torque_contacts(self, cands: ContactCandidates, tau_Nm: F64,
                        config: TorqueConfig) -> tuple[B, F64]:
        """The accepted mask (n,) over ``cands`` and the forces (n, 3) N of the torque stage."""
        ...


class LocalContacts:
    """Both stages in this process (owns one pinocchio workspace: not thread-safe)."""

    def __init__(self, hand: HandModel, obj: ObjectModel) -> None:
        self.hand, self.obj = hand, obj
        self._ws = hand.new_workspace()
        self._chains = finger_chains(hand)

    def candidates(self, X_PO: F64, q_rad: F64, max_distance_m: float, keep: Keep = Keep.ALL,
                   touch_distance_m: float = 0.0) -> ContactCandidates:
        return contacts_from_gjk(self.hand, self._ws, self.obj, X_PO, q_rad,
                                 max_distance_m=max_distance_m, keep=keep, fingers=self._chains,
                                 touch_distance_m=touch_distance_m)

    def torque_contacts(self, cands: ContactCandidates, tau_Nm: F64,
                        config: TorqueConfig) -> tuple[B, F64]:
        return infer_torque_contacts(cands, tau_Nm, self._chains, config)
