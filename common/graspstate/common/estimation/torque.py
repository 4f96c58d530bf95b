"""Contact forces from joint torques, and torque contacts (paper Section III-B, Eq. 20).

Sign convention (derived from virtual work, quasi-static): let ``tau`` (nq,) N m be the torque the
actuators apply to the joints, positive along each joint's positive direction (MuJoCo's
``qfrc_actuator``; what a torque sensor in the drive train reads), and ``f_i`` the force the object
exerts on link i at ``c_f``. A virtual joint motion ``dq`` moves the contact points by ``J dq``;
with the fingers at rest the actuator work balances the contact work,
``tau . dq + sum_i f_i . J_i dq = 0``, so ``tau = -J^T f = J^T lambda`` with
``lambda_i = -f_i``: **lambda is the force the link applies to the object** (Newton's third law),
as in the paper. Hence ``lambda = (J^T)^+ tau``.

Torque contact: a candidate whose ``lambda_i`` pushes into the object, i.e. lies in the friction
cone around the inward surface normal ``-normal_P`` (``normal_P`` points out of the object towards
the link, see :mod:`.contacts`): ``angle(lambda_i, -normal_P) <= friction angle``, and whose
magnitude exceeds the threshold. A pulling force (pointing out of the object) is never a contact.

Gravity and actuator offsets in the measured torques are not removed here: ``tau`` is taken as
given (a caller that knows them subtracts them first).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from graspstate.common.estimation.contacts import ContactCandidates
from graspstate.common.models.hand import HandModel

F64 = NDArray[np.float64]
B = NDArray[np.bool_]


@dataclass(frozen=True)
class TorqueConfig:
    """Parameters of the torque contact test."""

    friction_angle_rad: float = math.radians(45.0)  # half-angle of the friction cone
    # A force must be larger than this to count. The paper's 5 N accepted 31 % of the
    # non-touching candidates at the true state on the project hand; see docs/results.md.
    force_threshold_N: float = 8.0
    rcond: float = 1e-3  # relative singular value cut-off of the pseudo-inverse of J^T
    # Which candidates the stage sees: all penetrating ones (d < touch_distance_m) and, with
    # nearest_per_chain, only the nearest other one per finger (else every candidate).
    nearest_per_chain: bool = True
    touch_distance_m: float = 0.0
    # Penetrating candidates explain the torques before the ones with a gap (see
    # infer_torque_contacts); False: all seen candidates in one pseudo-inverse (the paper's form).
    kinematic_first: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.friction_angle_rad <= math.pi / 2:
            raise ValueError(f"friction_angle_rad is {self.friction_angle_rad}, expected [0, pi/2]")
        if not (math.isfinite(self.force_threshold_N) and self.force_threshold_N >= 0.0):
            raise ValueError(f"force_threshold_N is {self.force_threshold_N}, expected >= 0")
        if not 0.0 < self.rcond < 1.0:
            raise ValueError(f"rcond is {self.rcond}, expected in (0, 1)")


@dataclass(frozen=True)
class TorqueContactResult:
    """Forces and the test results per candidate (n = len(candidates)).

    - ``forces_N`` (n, 3) N, in P: force each link applies to the object, ``(J^T)^+ tau``.
    - ``in_cone`` (n,): angle between the force and the inward normal <= the friction angle.
    - ``above_threshold`` (n,): ``|force| > force_threshold_N``.
    - ``accepted`` (n,): both.
    """

    forces_N: F64
    in_cone: B
    above_threshold: B
    accepted: B


@functools.lru_cache(maxsize=64)
def _gelsd_lwork(m: int, n: int) -> tuple[int, int]:
    """LAPACK ``dgelsd`` work sizes (real, integer) for an (m, n) matrix and one right side."""
    work, iwork, info = lapack.dgelsd_lwork(m, n, 1, 1e-3)
    if info != 0:
        raise RuntimeError(f"dgelsd_lwork failed with info {info}")
    return int(work), int(iwork)


def contact_forces(cands: ContactCandidates, tau_Nm: ArrayLike, *, rcond: float = 1e-3) -> F64:
    """``lambda = (J^T)^+ tau`` (n, 3) N: the forces the links apply to the object, in P.

    All candidates' Jacobians are stacked into ``J`` (3n, nq); ``rcond`` cuts singular values below
    ``rcond * max`` (a link with fewer than three joints above it, or two candidates on one finger,
    leave directions the torques cannot see: those components come out as zero, the minimum-norm
    solution).
    """
    tau = np.asarray(tau_Nm, dtype=float)
    if tau.shape != (cands.nq,):
        raise ValueError(f"tau_Nm has shape {tau.shape}, expected ({cands.nq},)")
    return _forces(cands.J, tau, rcond)


def _forces(J: F64, tau: F64, rcond: float) -> F64:
    """:func:`contact_forces` on the point Jacobians ``J`` (k, 3, nq) alone."""
    if len(J) == 0:
        return np.zeros((0, 3))
    J_T = J.reshape(-1, J.shape[2]).T  # (nq, 3k), Fortran order: what LAPACK wants
    nq, rows = J_T.shape
    b = np.zeros((max(nq, rows), 1))
    b[:nq, 0] = tau
    if np.isfinite(J_T).all() and np.isfinite(tau).all():
        # The minimum-norm least-squares solution by SVD with the same cut-off as
        # np.linalg.pinv (singular values <= rcond * max are zero), without forming the
        # pseudo-inverse: ~2.5x faster here.
        x, _, _, info = lapack.dgelsd(J_T, b, *_gelsd_lwork(nq, rows), rcond)
        if info == 0:
            return x[:rows, 0].reshape(-1, 3)
    return (np.linalg.pinv(J_T, rcond=rcond) @ tau).reshape(-1, 3)  # failed, or NaN: as numpy


def _accepted(forces: F64, normals: F64, friction_angle_rad: float,
              force_threshold_N: float) -> tuple[B, B]:
    """Per force (k, 3): inside the friction cone around the inward normal, above threshold."""
    mag = np.sqrt(np.einsum("ij,ij->i", forces, forces))
    # Inward component >= |f| cos(angle) <=> angle to -normal <= friction angle; zero forces fail.
    inward = -np.einsum("ij,ij->i", forces, normals)
    return (mag > 0.0) & (inward >= mag * math.cos(friction_angle_rad)), mag > force_threshold_N


def torque_contact_forces(
    cands: ContactCandidates,
    tau_Nm: ArrayLike,
    *,
    friction_angle_rad: float = math.radians(45.0),
    force_threshold_N: float = 5.0,
    rcond: float = 1e-3,
) -> TorqueContactResult:
    """Forces from the measured torques ``tau_Nm`` (nq,) and the friction-cone and threshold
    tests of each candidate (see the module text for the signs). The keyword defaults are the
    paper's; the estimator and the torque service pass :class:`TorqueConfig` (8 N by default)."""
    forces = contact_forces(cands, tau_Nm, rcond=rcond)
    in_cone, above = _accepted(forces, cands.normal_P, friction_angle_rad, force_threshold_N)
    return TorqueContactResult(forces, in_cone, above, in_cone & above)


def finger_chains(hand: HandModel) -> NDArray[np.int64]:
    """Per entry of ``hand.links``, the finger it belongs to: the id of the first joint below the
    first branching point of the kinematic tree on its way from the root (so a wrist above the
    fingers belongs to no finger); -1 for links on the trunk (palm, wrist). Any URDF."""
    model = hand.pin_model
    children = np.zeros(model.njoints, dtype=int)
    for j in range(1, model.njoints):
        children[model.parents[j]] += 1
    chains = []
    for link in hand.links:
        joint = model.frames[link.frame_id].parentJoint
        chain = -1
        for k in list(model.supports[joint])[1:]:  # from the root outwards
            if children[model.parents[k]] > 1:
                chain = int(k)
                break
        chains.append(chain)
    return np.array(chains, dtype=np.int64)


def torque_candidate_mask(cands: ContactCandidates, chains: NDArray[np.int64],
                          touch_distance_m: float = 0.0) -> B:
    """Which candidates the torque stage sees: the penetrating ones (``d < touch_distance_m``)
    and, per finger (``chains`` from :func:`finger_chains`), the nearest of the others. With
    several candidates on one finger the pseudo-inverse spreads its force over all of them and
    reports false contacts."""
    d = np.asarray(cands.distance_m)
    keep = d < touch_distance_m
    link_chain = chains[np.asarray(cands.link_index, dtype=int)]
    # the others on a finger (trunk links, chain -1, say nothing to the finger torques), by
    # finger and then distance: the first of each finger is its nearest
    others = np.flatnonzero(~keep & (link_chain >= 0))
    if others.size:
        order = others[np.lexsort((d[others], link_chain[others]))]
        first = np.ones(order.size, dtype=bool)
        first[1:] = link_chain[order[1:]] != link_chain[order[:-1]]
        keep[order[first]] = True
    return keep


def infer_torque_contacts(cands: ContactCandidates, tau_Nm: ArrayLike,
                          chains: NDArray[np.int64] | None, config: TorqueConfig) -> tuple[B, F64]:
    """The torque stage as both the estimator and the torque service run it: the accepted mask
    over all ``cands`` (n,) and the forces (n, 3) N (zero for candidates the stage did not see).
    ``chains`` None: every candidate is seen.

    ``config.kinematic_first``: the penetrating candidates (kinematic contacts, seen anyway)
    explain the torques first, ``lambda_k = (J_k^T)^+ tau``; only what they leave,
    ``tau - J_k^T lambda_k``, is attributed to the candidates with a gap. Solved jointly, the
    pseudo-inverse spreads a finger's force over its touching and its nearby links and accepts
    the nearby ones (at the true state of the shipped ketchup run, two false contacts per sample).
    """
    n = len(cands)
    seen = np.ones(n, dtype=bool)
    if config.nearest_per_chain and chains is not None:
        seen = torque_candidate_mask(cands, chains, config.touch_distance_m)
    kin = seen & (np.asarray(cands.distance_m) < config.touch_distance_m)
    gap = seen & ~kin
    accepted = np.zeros(n, dtype=bool)
    forces = np.zeros((n, 3))
    tau = np.asarray(tau_Nm, dtype=float)
    if tau.shape != (cands.nq,):
        raise ValueError(f"tau_Nm has shape {tau.shape}, expected ({cands.nq},)")
    groups = [seen] if not (config.kinematic_first and kin.any() and gap.any()) else [kin, gap]
    for group in groups:
        idx = np.flatnonzero(group)
        J = cands.J[idx]
        f = _forces(J, tau, config.rcond)
        in_cone, above = _accepted(f, cands.normal_P[idx], config.friction_angle_rad,
                                   config.force_threshold_N)
        accepted[idx[in_cone & above]] = True
        forces[idx] = f
        if group is not groups[-1]:  # what these contacts explain is not left for the next
            tau = tau - np.einsum("kij,ki->j", J, f)
    return accepted, forces
