"""Interim estimates: the joint states that arrive while a fusion step is still being computed.

A fusion step over the pipeline waits for its contact queries (about 2 ms per IEKF iteration on
one host), and at a 1 kHz joint rate several joint states arrive meanwhile. A controller should
not wait for them: :meth:`GraspEKF.extrapolator
<graspstate.common.estimation.estimator.GraspEKF.extrapolator>` hands out an
:class:`Extrapolator`, a copy of what a predicted step reads (posterior, the last joint state,
the twist map of the last fusion step's contacts, the health window), which predicts each new
joint state as a predicted step would (over a longer interval when joint states were skipped),
from the estimate before the fusion step, without touching the estimator. Its estimates are
flagged ``predicted`` and ``interim``; once the fusion step is done the estimator steps the
same joint states itself and those estimates (flagged ``corrected`` by the service) replace the
interim ones, so the last estimate published for a stamp is the one an offline run gives.

An interim estimate carries the ``seq`` of the estimate it was extrapolated from.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from graspstate.common.estimation import ekf
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import ContactCandidates
from graspstate.common.estimation.health import HealthMonitor
from graspstate.common.messages import GraspEstimate, JointState, Pose
from graspstate.common.models.hand import HandModel

if TYPE_CHECKING:
    from graspstate.common.estimation.estimator import StepInputs

F64 = NDArray[np.float64]
ContactMessages = bool | Literal["fused"]


def estimate_message(mode: str, hand: HandModel, stamp_ns: int, state: ekf.EkfState, seq: int,
                     health: HealthMonitor, used: ContactCandidates | None, forces: F64 | None,
                     flags: list[str], contact_messages: ContactMessages) -> GraspEstimate:
    """The :class:`GraspEstimate` of ``state`` at ``stamp_ns``, with the contacts ``used`` (and
    their torque ``forces``) if ``contact_messages`` asks for them and the health at the stamp."""
    contacts = []
    if (used is not None and contact_messages and len(used.distance_m)
            and not (contact_messages == "fused" and "predicted" in flags)):
        contacts = used.to_messages(hand, forces)
    report = health.report(stamp_ns)
    return GraspEstimate(
        stamp_ns=stamp_ns, seq=seq, mode=mode, X_PO=Pose.from_matrix(state.X_PO),
        pose_covariance=state.P[:6, :6].ravel().tolist(), bias_rad=state.bias_rad.tolist(),
        bias_std_rad=state.bias_std_rad.tolist(), contacts=contacts, flags=flags,
        health=report.state.value, nis_ratio=report.nis_ratio, nis_bound=report.nis_bound,
        features_fused=report.features_fused, features_gated=report.features_gated,
        feature_sets_fused=report.feature_sets_total)


class Extrapolator:
    """Predicted estimates from a frozen copy of an estimator (see the module docstring).

    ``inputs_of`` turns a JointState into the estimator's step inputs (joint order by name), or
    None for unknown names; it must not read state the estimator changes.
    """

    def __init__(self, *, mode: str, hand: HandModel, config: EkfConfig, state: ekf.EkfState,
                 last_inputs: StepInputs, drive: ekf.TwistMap | None,
                 used: ContactCandidates | None, forces: F64 | None, health: HealthMonitor,
                 seq: int, contact_messages: ContactMessages,
                 inputs_of: Callable[[JointState], StepInputs | None]) -> None:
        self.mode, self.hand, self.config = mode, hand, config
        self._state, self._last = state, last_inputs
        self._drive, self._used, self._forces = drive, used, forces
        self._health, self._seq = health, seq
        self._contact_messages, self._inputs_of = contact_messages, inputs_of

    def step(self, js: JointState) -> GraspEstimate | None:
        """The interim estimate at ``js``'s stamp (None: not after the last one, or names that do
        not match the hand; the estimator will count it when it steps it)."""
        if js.stamp_ns <= self._last.stamp_ns:
            return None
        inputs = self._inputs_of(js)
        if inputs is None:
            return None
        self._state = ekf.predict_between(self._state, self._last.q_meas_rad,
                                          self._last.stamp_ns, inputs.q_meas_rad,
                                          inputs.stamp_ns, self._drive, self.config)
        self._last = inputs
        return estimate_message(self.mode, self.hand, inputs.stamp_ns, self._state, self._seq,
                                self._health, self._used, self._forces,
                                ["predicted", "interim"], self._contact_messages)
