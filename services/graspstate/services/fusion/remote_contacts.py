"""The estimator's contact source as queries to the kinematics and torque services (Zenoh).

:class:`RemoteContacts` implements
:class:`~graspstate.common.estimation.contact_source.ContactSource` with one
:class:`~graspstate.common.messages.ContactQuery` per candidate search and one
:class:`~graspstate.common.messages.TorqueQuery` per torque stage. Poses travel as 4x4 float64
matrices and every float as msgpack float64, so the answers equal the in-process ones bit for bit.
No reply within ``timeout_s``, or an error reply, raises
:class:`~graspstate.common.estimation.contact_source.ContactSourceError` (the estimator then
leaves its state as before the step).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import zenoh
from numpy.typing import NDArray

from graspstate.common import messages
from graspstate.common.estimation.contact_source import ContactSourceError
from graspstate.common.estimation.contacts import ContactCandidates, Keep
from graspstate.common.estimation.torque import TorqueConfig
from graspstate.common.log import get_logger
from graspstate.common.messages import SceneInit
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel

F64 = NDArray[np.float64]
B = NDArray[np.bool_]
log = get_logger("fusion.contacts")


class Queriers:
    """The two Zenoh queriers of a fusion process (one pair for its lifetime, shared by runs)."""

    def __init__(self, session: zenoh.Session, kinematics_key: str, torque_key: str, *,
                 timeout_s: float = 1.0) -> None:
        self.kinematics_key, self.torque_key, self.timeout_s = kinematics_key, torque_key, timeout_s
        self.kinematics = session.declare_querier(kinematics_key, timeout=timeout_s)
        self.torque = session.declare_querier(torque_key, timeout=timeout_s)

    def ask(self, torque: bool, request: messages.Message, reply_type: type[messages.M],
            ) -> messages.M:
        """The one reply to ``request`` (on the torque or the kinematics key), decoded."""
        querier, key = ((self.torque, self.torque_key) if torque
                        else (self.kinematics, self.kinematics_key))
        for reply in querier.get(payload=messages.encode(request)):
            if reply.ok is not None:
                try:
                    return messages.decode(reply_type, reply.ok.payload.to_bytes())
                except messages.MessageError as exc:
                    raise ContactSourceError(f"{key}: bad reply: {exc}") from None
            err = reply.err
            text = err.payload.to_string() if err is not None else "unknown error"
            raise ContactSourceError(f"{key}: error reply: {text}")
        raise ContactSourceError(f"{key}: no reply within {self.timeout_s:g} s (is the service "
                                 "running and connected?)")

    def factory(self) -> Callable[[HandModel, ObjectModel, SceneInit], RemoteContacts]:
        """A :data:`~graspstate.services.fusion.core.ContactsFactory` for these queriers; each
        source is primed (:meth:`RemoteContacts.prime`) when its run starts."""

        def make(hand: HandModel, _obj: ObjectModel, scene: SceneInit) -> RemoteContacts:
            source = RemoteContacts(self, hand, scene)
            source.prime()
            return source

        return make


class RemoteContacts:
    """The contacts of one run (its hand and the models its SceneInit names), asked remotely."""

    def __init__(self, queriers: Queriers, hand: HandModel, scene: SceneInit) -> None:
        self.queriers, self.hand, self.scene = queriers, hand, scene
        self._seq = 0
        self.stamp_ns = 0  # the stamp the queries carry (the service sets the step's)

    def prime(self) -> None:
        """One query of each kind at the initial estimate, before the first joint state: the
        services load the run's models now, not during the first fusion step. A failure is
        logged, not raised (the steps will say it again)."""
        try:
            X = self.scene.X_PO_init.matrix()
            cands = self.candidates(X, np.zeros(self.hand.nq), 0.01)
            self.torque_contacts(cands, np.zeros(self.hand.nq), TorqueConfig())
        except ContactSourceError as exc:
            log.warning("priming the contact services failed: %s", exc)

    def candidates(self, X_PO: F64, q_rad: F64, max_distance_m: float, keep: Keep = Keep.ALL,
                   touch_distance_m: float = 0.0) -> ContactCandidates:
        self._seq += 1
        query = messages.ContactQuery(
            stamp_ns=self.stamp_ns, seq=self._seq, hand_model=self.scene.hand_model,
            object_model=self.scene.object_model, X_PO=np.asarray(X_PO).ravel().tolist(),
            q_rad=np.asarray(q_rad).tolist(), max_distance_m=float(max_distance_m),
            keep=keep.value, touch_distance_m=float(touch_distance_m))
        reply = self.queriers.ask(False, query, messages.CandidateSet)
        try:
            return ContactCandidates.from_arrays(reply.candidates, self.hand)
        except ValueError as exc:
            raise ContactSourceError(f"{self.queriers.kinematics_key}: reply does not fit the "
                                     f"hand: {exc}") from None

    def torque_contacts(self, cands: ContactCandidates, tau_Nm: F64,
                        config: TorqueConfig) -> tuple[B, F64]:
        self._seq += 1
        query = messages.TorqueQuery(
            stamp_ns=self.stamp_ns, seq=self._seq, hand_model=self.scene.hand_model,
            candidates=cands.to_arrays(self.hand), tau_Nm=np.asarray(tau_Nm).tolist(),
            friction_angle_rad=config.friction_angle_rad,
            force_threshold_N=config.force_threshold_N, rcond=config.rcond,
            nearest_per_chain=config.nearest_per_chain, touch_distance_m=config.touch_distance_m,
            kinematic_first=config.kinematic_first)
        reply = self.queriers.ask(True, query, messages.TorqueForces)
        if len(reply.accepted) != len(cands):
            raise ContactSourceError(f"{self.queriers.torque_key}: {len(reply.accepted)} "
                                     f"answers for {len(cands)} candidates")
        return (np.asarray(reply.accepted, dtype=bool),
                np.asarray(reply.forces_N, dtype=float).reshape(-1, 3))
