"""How often the torque stage invents a contact: the torque stage run at the true state.

At each ground-truth sample of a recording the contact candidates are computed at the true
object pose and the true joints (``GroundTruth.q_true_rad``), and the torque stage
(:func:`~graspstate.common.estimation.torque.infer_torque_contacts`, the estimator's own
parameters) is fed the torques of the joint state with the same stamp, as measured. Of the
candidates it accepts, those with a gap (``d >= touch_distance_m``) are the contacts that only
the torques add; one is **false** when its link is not among the links the simulator reports
touching (``GroundTruth.contact_links``). A false torque contact at the true state is one the
estimator would fuse even with a perfect estimate: it pulls the object onto a link that does
not touch it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import contacts_from_gjk
from graspstate.common.estimation.torque import finger_chains, infer_torque_contacts
from graspstate.common.evaluation import find_key, open_run
from graspstate.common.messages import GroundTruth, JointState
from graspstate.common.recording import RecordingError


@dataclass(frozen=True, slots=True)
class TorqueAudit:
    """Counts over one recording's ground-truth samples that had a joint state (torques)."""

    recording: str
    scenario: str
    samples: int
    duration_s: float
    gap_candidates: int  # candidates with a gap the torque stage saw
    accepted_gap: int  # of those, accepted as torque contacts
    false_accepted: int  # accepted, and the link does not touch the object
    true_gap_accepted: int  # accepted, and the link does touch (a true contact with a gap)

    @property
    def false_share(self) -> float:
        """False contacts among the accepted gap contacts (nan if none was accepted)."""
        return self.false_accepted / self.accepted_gap if self.accepted_gap else float("nan")

    @property
    def false_per_sample(self) -> float:
        return self.false_accepted / self.samples if self.samples else float("nan")

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["false_share"] = self.false_share
        out["false_per_sample"] = self.false_per_sample
        return out


def audit_torque_contacts(path: Path | str, config: EkfConfig | None = None) -> TorqueAudit:
    """The torque stage at the true state over ``path`` (see the module docstring).

    Raises :class:`~graspstate.common.recording.RecordingError` for a recording without ground
    truth, joint states or torques.
    """
    path = Path(path)
    cfg = config or EkfConfig()
    reader, keys, scene, hand, obj = open_run(path)
    ws = hand.new_workspace()
    chains = finger_chains(hand)
    tcfg = cfg.torque_config()
    names = list(hand.joint_names)
    taus: dict[int, np.ndarray] = {}
    samples = gap = acc = false = true_gap = 0
    first = last = None
    for rec in reader.messages(keys=[find_key(keys, "hand/joint_state", path),
                                     find_key(keys, "ground_truth", path)]):
        msg = rec.message
        if isinstance(msg, JointState):
            if msg.tau_Nm is None:
                raise RecordingError(f"{path}: joint state {msg.seq} carries no torques")
            order = [msg.names.index(n) for n in names]
            taus = {msg.stamp_ns: np.asarray(msg.tau_Nm, dtype=float)[order]}  # truth follows
            continue
        if not isinstance(msg, GroundTruth) or msg.stamp_ns not in taus:
            continue
        first = msg.stamp_ns if first is None else first
        last = msg.stamp_ns
        samples += 1
        cands = contacts_from_gjk(hand, ws, obj, msg.X_PO.matrix(), np.asarray(msg.q_true_rad),
                                  max_distance_m=cfg.max_distance_m)
        if len(cands) == 0:
            continue
        accepted, _ = infer_torque_contacts(cands, taus[msg.stamp_ns], chains, tcfg)
        has_gap = np.asarray(cands.distance_m) >= cfg.touch_distance_m
        touching = np.array([hand.links[int(i)].name in msg.contact_links
                             for i in cands.link_index])
        gap += int(has_gap.sum())
        acc += int((accepted & has_gap).sum())
        false += int((accepted & has_gap & ~touching).sum())
        true_gap += int((accepted & has_gap & touching).sum())
    if samples == 0 or first is None or last is None:
        raise RecordingError(f"{path}: no ground truth at a joint state's stamp")
    return TorqueAudit(str(path), scene.scenario, samples, (last - first) * 1e-9, gap, acc,
                       false, true_gap)
