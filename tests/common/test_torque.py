"""Contact forces from joint torques (lambda = (J^T)^+ tau), the friction cone and the threshold.

The project hand with known forces, and a MuJoCo finger pressing on a wall for the sign of tau.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common import messages
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import ContactCandidates, contacts_from_gjk
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.estimation.torque import (
    TorqueConfig,
    contact_forces,
    finger_chains,
    torque_contact_forces,
)
from graspstate.common.grasp_synthesis import grid_touching_state
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.services.kinematics.core import KinematicsCore
from graspstate.services.torque.core import TorqueCore
from tests.common.grasp_scenes import write_box_object


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.from_urdf(DEFAULT_HAND_URDF)


def _disjoint_fingertips(hand: HandModel, q: np.ndarray, count: int) -> list[tuple[int, np.ndarray,
                                                                                      np.ndarray]]:
    """``count`` links on different chains (no shared joint) whose J at the link centre has rank 3:
    ``(link, c_P, J)`` each. Found from the kinematics alone, no link names."""
    ws = hand.new_workspace()
    X_PF = hand.link_poses(q, ws)
    picked, used = [], np.zeros(hand.nq, bool)
    for li in reversed(range(len(hand.links))):  # URDF tree order: tips come late
        c = X_PF[li, :3, :3] @ hand.links[li].center_F + X_PF[li, :3, 3]
        J = hand.point_jacobian(ws, li, c)
        cols = np.abs(J).max(axis=0) > 1e-9
        if np.linalg.matrix_rank(J, tol=1e-4) == 3 and not np.any(cols & used):
            picked.append((li, c, J))
            used |= cols
    assert len(picked) >= count
    return picked[:count]


def _candidates(hand: HandModel, tips: list[tuple[int, np.ndarray, np.ndarray]],
                normals: np.ndarray) -> ContactCandidates:
    n = len(tips)
    c = np.array([t[1] for t in tips])
    return ContactCandidates(np.array([t[0] for t in tips]), np.zeros(n, int), c, c,
                             normals, np.zeros(n), np.array([t[2] for t in tips]))


def _pushing(normal: np.ndarray, angle_rad: float, magnitude_N: float,
             rng: np.random.Generator) -> np.ndarray:
    """A force at ``angle_rad`` from the inward normal ``-normal`` (any azimuth)."""
    t = np.cross(normal, rng.normal(size=3))
    t /= np.linalg.norm(t)
    return magnitude_N * (-math.cos(angle_rad) * normal + math.sin(angle_rad) * t)


def _grasp_q(hand: HandModel) -> np.ndarray:
    return hand.q_lower + 0.3 * (hand.q_upper - hand.q_lower)


@pytest.mark.parametrize("count", [2, 3, 4])
def test_forces_recovered_on_different_fingers(hand: HandModel, count: int) -> None:
    rng = np.random.default_rng(count)
    tips = _disjoint_fingertips(hand, _grasp_q(hand), count)
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    lam = np.array([_pushing(n, rng.uniform(0, 0.6), rng.uniform(6, 20), rng) for n in normals])
    cands = _candidates(hand, tips, normals)
    tau = sum(J.T @ f for (_, _, J), f in zip(tips, lam, strict=True))  # tau = J^T lambda
    res = torque_contact_forces(cands, tau)
    np.testing.assert_allclose(res.forces_N, lam, atol=1e-8)
    assert res.accepted.all() and res.in_cone.all() and res.above_threshold.all()
    assert res.forces_N.shape == (count, 3) and res.accepted.dtype == bool


@pytest.mark.parametrize(("angle_deg", "magnitude_N", "in_cone", "above"), [
    (30.0, 8.0, True, True), (44.0, 8.0, True, True), (46.0, 8.0, False, True),
    (60.0, 8.0, False, True), (120.0, 8.0, False, True),  # 120: pulls the object
    (10.0, 3.0, True, False), (10.0, 5.5, True, True),
])
def test_cone_and_threshold(hand: HandModel, angle_deg: float, magnitude_N: float,
                            in_cone: bool, above: bool) -> None:
    rng = np.random.default_rng(int(angle_deg))
    tips = _disjoint_fingertips(hand, _grasp_q(hand), 2)
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    lam = np.array([_pushing(normals[0], math.radians(angle_deg), magnitude_N, rng),
                    _pushing(normals[1], 0.2, 10.0, rng)])  # a good contact beside it
    tau = sum(J.T @ f for (_, _, J), f in zip(tips, lam, strict=True))
    res = torque_contact_forces(_candidates(hand, tips, normals), tau)
    assert (bool(res.in_cone[0]), bool(res.above_threshold[0])) == (in_cone, above)
    assert bool(res.accepted[0]) == (in_cone and above)
    assert res.accepted[1]


def test_angle_and_threshold_are_configurable(hand: HandModel) -> None:
    rng = np.random.default_rng(1)
    tips = _disjoint_fingertips(hand, _grasp_q(hand), 1)
    normal = np.array([[0.0, 1.0, 0.0]])
    lam = _pushing(normal[0], math.radians(60.0), 3.0, rng)
    cands = _candidates(hand, tips, normal)
    tau = tips[0][2].T @ lam
    assert not torque_contact_forces(cands, tau).accepted[0]
    assert torque_contact_forces(cands, tau, friction_angle_rad=math.radians(65.0),
                                 force_threshold_N=2.5).accepted[0]
    assert not torque_contact_forces(cands, tau, friction_angle_rad=math.radians(65.0),
                                     force_threshold_N=3.5).accepted[0]
    core = TorqueCore(TorqueConfig(friction_angle_rad=math.radians(65.0), force_threshold_N=2.5))
    accepted, forces = core.infer(cands, tau)
    assert len(accepted) == 1
    np.testing.assert_allclose(forces[0], lam, atol=1e-9)
    with pytest.raises(ValueError):
        TorqueConfig(friction_angle_rad=2.0)


def test_two_contacts_on_one_finger_reproduce_the_torques(hand: HandModel) -> None:
    """Underdetermined (6 unknowns, 4 joints): the minimum-norm forces still give back tau."""
    q = _grasp_q(hand)
    ws = hand.new_workspace()
    X_PF = hand.link_poses(q, ws)
    li = _disjoint_fingertips(hand, q, 1)[0][0]
    parent = li - 1  # the next link up the same finger (tree order), shares its joints
    pts = [X_PF[k, :3, 3] + X_PF[k, :3, 0] * 0.01 for k in (li, parent)]
    Js = [hand.point_jacobian(ws, k, p) for k, p in zip((li, parent), pts, strict=True)]
    assert np.any(np.abs(Js[1]) > 1e-6)
    tau = np.random.default_rng(2).normal(size=hand.nq) * 0.1
    used = np.abs(Js[0]).max(axis=0) > 1e-9
    tau[~used] = 0.0  # torques on this finger's joints only
    cands = ContactCandidates(np.array([li, parent]), np.zeros(2, int), np.array(pts),
                              np.array(pts), np.tile([0.0, 0.0, 1.0], (2, 1)), np.zeros(2),
                              np.array(Js))
    f = contact_forces(cands, tau)
    np.testing.assert_allclose(sum(J.T @ fi for J, fi in zip(Js, f, strict=True)), tau,
                               atol=1e-9)


def test_empty_and_bad_input(hand: HandModel) -> None:
    empty = ContactCandidates.empty(hand.nq)
    res = torque_contact_forces(empty, np.zeros(hand.nq))
    assert res.forces_N.shape == (0, 3) and res.accepted.shape == (0,)
    with pytest.raises(ValueError):
        torque_contact_forces(empty, np.zeros(hand.nq + 1))
    with pytest.raises(ValueError):
        TorqueCore().infer(empty, np.full(hand.nq, np.nan))


def test_torque_core_messages(hand: HandModel) -> None:
    rng = np.random.default_rng(4)
    tips = _disjoint_fingertips(hand, _grasp_q(hand), 3)
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    lam = np.array([_pushing(normals[0], 0.3, 9.0, rng), _pushing(normals[1], 1.2, 9.0, rng),
                    _pushing(normals[2], 0.1, 7.0, rng)])  # the second is outside the cone
    tau = sum(J.T @ f for (_, _, J), f in zip(tips, lam, strict=True))
    cands = _candidates(hand, tips, normals)
    core = TorqueCore(TorqueConfig(force_threshold_N=5.0))  # the paper's threshold
    contact_set = messages.ContactSet(stamp_ns=5, contacts=cands.to_messages(hand), nq=hand.nq)
    out = core.infer_message(messages.decode(messages.ContactSet,
                                             messages.encode(contact_set)), tau, hand, 5, 1)
    back = messages.decode(messages.TorqueContacts, messages.encode(out))
    assert [c.link for c in back.contacts] == [hand.links[tips[k][0]].name for k in (0, 2)]
    forces: list[list[float]] = []
    for c in back.contacts:
        assert c.force_N is not None  # set on every contact of a TorqueContacts
        forces.append(c.force_N)
    np.testing.assert_allclose(forces, lam[[0, 2]], atol=1e-8)


# --------------------------------------------------------------------------------------------
# The sign of tau, from physics: a MuJoCo finger pressing its tip on a wall
# --------------------------------------------------------------------------------------------

_INERTIAL = ('<inertial><mass value="0.05"/>'
             '<inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>')
_FINGER = f"""<robot name="finger">
  <link name="palm">{_INERTIAL}</link>
  <link name="proximal">{_INERTIAL}<collision><origin xyz="0.025 0 0"/>
    <geometry><box size="0.04 0.01 0.01"/></geometry></collision></link>
  <link name="tip">{_INERTIAL}<collision><origin xyz="0.04 0 0"/>
    <geometry><sphere radius="0.008"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="palm"/><child link="proximal"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="5" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="proximal"/><child link="tip"/>
    <origin xyz="0.05 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="5"
    velocity="1"/></joint>
</robot>
"""
_WALL_HALF = (0.02, 0.05, 0.02)
_WALL_AT = (0.095, 0.0, 0.0)  # its -x face at x = 0.075 m in the palm (= world) frame


def test_sign_of_tau_from_a_simulated_finger(tmp_path: Path) -> None:
    """MuJoCo at rest: the actuator torques (qfrc_actuator) balance the wall's push on the tip.
    The recovered force must push into the wall (accepted) with MuJoCo's contact force magnitude;
    the opposite sign of tau would pull (rejected)."""
    urdf = tmp_path / "finger.urdf"
    urdf.write_text(_FINGER)
    spec = mujoco.MjSpec.from_file(str(urdf))
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.worldbody.add_body(name="wall", pos=list(_WALL_AT)).add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=list(_WALL_HALF))
    for j in ("j1", "j2"):
        a = spec.add_actuator(name=j, target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gainprm[0] = 2.0
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[:3] = [0.0, -2.0, -0.02]
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:] = [0.2, 1.2]
    data.ctrl[:] = [-0.2, 0.6]  # beyond the wall: the tip presses on it
    for _ in range(20000):
        mujoco.mj_step(model, data)
    assert data.ncon == 1 and np.abs(data.qvel).max() < 1e-6
    f6 = np.zeros(6)
    mujoco.mj_contactForce(model, data, 0, f6)
    tau = data.qfrc_actuator.copy()

    hand = HandModel.from_urdf(urdf)
    wall = ObjectModel.load(write_box_object(tmp_path, _WALL_HALF, "wall"))
    X_PO = fr.pose(np.eye(3), _WALL_AT)
    cands = contacts_from_gjk(hand, hand.new_workspace(), wall, X_PO, data.qpos.copy())
    assert [hand.links[i].name for i in cands.link_index] == ["tip"]
    np.testing.assert_allclose(cands.normal_P[0], [-1.0, 0.0, 0.0], atol=1e-6)  # out of the wall
    res = torque_contact_forces(cands, tau, force_threshold_N=1.0)
    assert res.accepted[0]
    assert res.forces_N[0, 0] > 0.0  # the tip pushes the wall along +x
    assert np.linalg.norm(res.forces_N[0]) == pytest.approx(np.linalg.norm(f6[:3]), rel=0.05)
    assert not torque_contact_forces(cands, -tau, force_threshold_N=1.0).in_cone[0]


@pytest.mark.parametrize("n", [1, 3, 5, 8])
def test_forces_equal_the_pseudo_inverse_with_its_cutoff(n: int) -> None:
    """The LAPACK least-squares solve gives ``np.linalg.pinv(J^T, rcond) @ tau``, including
    the cut of singular values at ``rcond * max`` on both sides of the cutoff."""
    nq = 16
    rng = np.random.default_rng(n)
    U, _ = np.linalg.qr(rng.normal(size=(nq, nq)))
    V, _ = np.linalg.qr(rng.normal(size=(3 * n, 3 * n)))
    k = min(nq, 3 * n)
    s = np.geomspace(2.0, 2e-5, k)  # spans 1e-3 * max: some kept, some cut
    J_T = U[:, :k] @ np.diag(s) @ V[:, :k].T  # (nq, 3n)
    J = J_T.T.reshape(n, 3, nq)
    cands = ContactCandidates(np.arange(n), np.zeros(n, int), np.zeros((n, 3)),
                              np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n), J)
    tau = rng.normal(size=nq)
    for rcond in (1e-3, 1e-2, 0.3):
        ref = (np.linalg.pinv(J_T, rcond=rcond) @ tau).reshape(-1, 3)
        got = contact_forces(cands, tau, rcond=rcond)
        np.testing.assert_allclose(got, ref, atol=1e-10 * max(1.0, np.abs(ref).max()))
    bad = tau.copy()
    bad[0] = np.nan  # not for LAPACK: numpy's answer, as before (NaN forces)
    np.testing.assert_array_equal(contact_forces(cands, bad),
                                  (np.linalg.pinv(J_T, rcond=1e-3) @ bad).reshape(-1, 3))


# --------------------------------------------------------------------------------------------
# Fingers of any URDF, and one torque stage for the estimator and the torque service
# --------------------------------------------------------------------------------------------

_WRIST_HAND = f"""<robot name="wristed">
  <link name="base">{_INERTIAL}</link>
  <link name="palm">{_INERTIAL}<collision><geometry><box size="0.06 0.06 0.02"/></geometry>
    </collision></link>
  <joint name="wrist" type="revolute"><parent link="base"/><child link="palm"/>
    <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="5" velocity="1"/></joint>
""" + "".join(f"""
  <link name="{f}_1">{_INERTIAL}<collision><origin xyz="0.02 0 0"/>
    <geometry><box size="0.04 0.01 0.01"/></geometry></collision></link>
  <link name="{f}_2">{_INERTIAL}<collision><origin xyz="0.02 0 0"/>
    <geometry><box size="0.04 0.01 0.01"/></geometry></collision></link>
  <joint name="{f}_j1" type="revolute"><parent link="palm"/><child link="{f}_1"/>
    <origin xyz="0.03 {y} 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="5"
    velocity="1"/></joint>
  <joint name="{f}_j2" type="revolute"><parent link="{f}_1"/><child link="{f}_2"/>
    <origin xyz="0.04 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="5"
    velocity="1"/></joint>""" for f, y in (("a", -0.02), ("b", 0.02))) + "\n</robot>\n"


def test_finger_chains_of_any_urdf(hand: HandModel, tmp_path) -> None:
    chains = finger_chains(hand)
    names = [link.name for link in hand.links]
    assert chains[names.index("palm")] == -1
    fingers: dict[int, set[str]] = {}
    for name, c in zip(names, chains, strict=True):
        if name != "palm":
            fingers.setdefault(c, set()).add(name.split("_")[0])
    # one chain per finger, each holding the links of exactly one finger
    assert len(fingers) == 4 and all(len(v) == 1 for v in fingers.values())
    # A wrist joint above the fingers belongs to no finger.
    path = tmp_path / "wristed.urdf"
    path.write_text(_WRIST_HAND)
    wristed = HandModel.from_urdf(path)
    by_name = dict(zip([lk.name for lk in wristed.links], finger_chains(wristed), strict=True))
    assert by_name["palm"] == -1
    assert by_name["a_1"] == by_name["a_2"] != by_name["b_1"] == by_name["b_2"]
    assert -1 not in (by_name["a_1"], by_name["b_1"])


def test_torque_core_for_hand_matches_the_estimator() -> None:
    hand = HandModel.from_urdf(DEFAULT_HAND_URDF)
    obj = ObjectModel.load("shampoo")
    q, X_PO = grid_touching_state(hand, obj)
    cands = KinematicsCore(hand, obj).candidates(X_PO, q)
    assert len(cands) >= 4
    scene = messages.example(messages.SceneInit)
    ekf = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, EkfConfig())
    core = TorqueCore.for_hand(hand)
    rng = np.random.default_rng(8)
    agreed = 0
    for _ in range(20):
        # Pushes of 6-20 N along the inward normals of the gap candidates, plus joint noise.
        gap_c = np.flatnonzero(np.asarray(cands.distance_m) >= 0.0)
        push = -cands.normal_P[gap_c] * rng.uniform(6.0, 20.0, size=(len(gap_c), 1))
        tau = np.einsum("kij,ki->j", cands.J[gap_c], push) + rng.normal(size=hand.nq) * 0.2
        used, forces = ekf.select_contacts(cands, tau)
        assert forces is not None  # joints+torque with a tau: the torque stage ran
        accepted, core_forces = core.infer(cands, tau)
        used_links = [int(li) for li in used.link_index]
        # Every contact the service accepts is one the estimator uses, with the same force ...
        for li, f in zip(accepted.link_index, core_forces, strict=True):
            np.testing.assert_allclose(forces[used_links.index(int(li))], f, atol=1e-12)
        # ... and every contact with a gap the estimator uses came from the torque stage.
        gap_used = {li for li, d in zip(used_links, used.distance_m, strict=True) if d >= 0.0}
        assert gap_used <= {int(li) for li in accepted.link_index}
        agreed += len(accepted)
    assert agreed > 0, "no torque contact was accepted: the comparison proved nothing"
