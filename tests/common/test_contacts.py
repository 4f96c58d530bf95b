"""Contact candidates (coal GJK/EPA + broad phase), their Jacobians, and the EKF's H rows.

Real coal and pinocchio, the project hand and objects; a one-link probe URDF and a box object
built in tmp_path for the analytic cases.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from graspstate.cli.bench import bench_contacts
from graspstate.common import frames as fr
from graspstate.common import messages
from graspstate.common.estimation.contacts import (
    ContactCandidates,
    Keep,
    broad_phase,
    contacts_from_gjk,
    grasp_matrix_rows,
    link_object_distance,
)
from graspstate.common.estimation.torque import finger_chains, torque_candidate_mask
from graspstate.common.grasp_synthesis import grid_touching_state
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.services.kinematics.core import KinematicsCore

HALF = 0.05  # the box object: a 0.1 m cube centred on O, split at x = 0 into two pieces
BLOCK = 0.01  # the probe link: a 0.02 m cube


def _write_obj(path: Path, lo: np.ndarray, hi: np.ndarray) -> None:
    """An axis-aligned box as an outward-oriented triangle OBJ."""
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                  for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {a} {b} {c}" for a, b, c in v]
    for a, b, c, d in quads:
        lines += [f"f {a + 1} {b + 1} {c + 1}", f"f {a + 1} {c + 1} {d + 1}"]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def box_object(tmp_path_factory: pytest.TempPathFactory) -> ObjectModel:
    d = tmp_path_factory.mktemp("box")
    (d / "parts").mkdir()
    (d / "pieces").mkdir()
    lo, hi = np.full(3, -HALF), np.full(3, HALF)
    _write_obj(d / "mesh.obj", lo, hi)
    _write_obj(d / "parts" / "body.obj", lo, hi)
    _write_obj(d / "pieces" / "piece_00.obj", lo, np.array([0.0, HALF, HALF]))
    _write_obj(d / "pieces" / "piece_01.obj", np.array([0.0, -HALF, -HALF]), hi)
    (d / "object.json").write_text(json.dumps({
        "name": "box", "mass_kg": 0.1, "friction": 0.5, "tags": [],
        "parts": [{"name": "body", "file": "parts/body.obj", "rgba": [1, 1, 1, 1],
                   "transparent": False}],
        "pieces": ["pieces/piece_00.obj", "pieces/piece_01.obj"]}))
    return ObjectModel.load(d)


def probe_hand(tmp_path: Path, rpy: tuple[float, float, float]) -> HandModel:
    """A link with a 0.02 m cube (rotated by ``rpy`` in its frame) on a z slide from the palm."""
    urdf = tmp_path / f"probe_{abs(hash(rpy))}.urdf"
    urdf.write_text(f"""<robot name="probe">
  <link name="palm"/>
  <joint name="slide" type="prismatic"><parent link="palm"/><child link="block"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="10" velocity="1"/></joint>
  <link name="block"><collision><origin xyz="0 0 0" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/>
    <geometry><box size="{2 * BLOCK} {2 * BLOCK} {2 * BLOCK}"/></geometry></collision></link>
</robot>""")
    return HandModel.from_urdf(urdf)


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.from_urdf(DEFAULT_HAND_URDF)


@pytest.fixture(scope="module")
def shampoo() -> ObjectModel:
    return ObjectModel.load("shampoo")


@pytest.fixture(scope="module")
def grasp(hand: HandModel, shampoo: ObjectModel) -> tuple[np.ndarray, np.ndarray]:
    return grid_touching_state(hand, shampoo)


# --------------------------------------------------------------------------------------------
# Analytic cases: a tilted cube's lowest vertex above/inside the box's top face
# --------------------------------------------------------------------------------------------

RPY = (0.3, 0.5, 0.2)  # generic: one vertex of the cube is the lowest


@pytest.mark.parametrize("gap", [0.004, 0.0005, -0.001, -0.003])
def test_vertex_on_face_distance_points_and_normal(tmp_path: Path, box_object: ObjectModel,
                                                   gap: float) -> None:
    probe = probe_hand(tmp_path, RPY)
    R_FS = fr.matrix_from_rpy(RPY)
    low = min((R_FS @ ((2 * np.array(s) - 1) * BLOCK) for s in np.ndindex(2, 2, 2)),
              key=lambda v: v[2])
    # Object: turned about z and shifted, so the lowest vertex is over piece 1 (x_O > 0).
    X_PO = fr.pose(fr.matrix_from_rpy((0.0, 0.0, 0.4)), (-0.02, 0.01, -HALF))
    q = np.array([gap - low[2]])  # the vertex sits `gap` above the top face z_P = 0
    cands = contacts_from_gjk(probe, probe.new_workspace(), box_object, X_PO, q)
    assert len(cands) == 1 and cands.link_index[0] == 0
    c_f_expected = np.array([0.0, 0.0, q[0]]) + low
    assert (fr.inverse(X_PO) @ np.append(c_f_expected, 1.0))[0] > 0.005  # over piece 1
    assert cands.piece_index[0] == 1
    assert cands.distance_m[0] == pytest.approx(gap, abs=1e-9)
    np.testing.assert_allclose(cands.c_f_P[0], c_f_expected, atol=1e-9)
    np.testing.assert_allclose(cands.c_o_P[0], c_f_expected * [1, 1, 0], atol=1e-9)
    np.testing.assert_allclose(cands.normal_P[0], [0.0, 0.0, 1.0], atol=1e-9)
    # The documented convention, both signs: c_f - c_o = d n.
    np.testing.assert_allclose(cands.c_f_P[0] - cands.c_o_P[0],
                               cands.distance_m[0] * cands.normal_P[0], atol=1e-12)
    np.testing.assert_allclose(cands.J[0], [[0.0], [0.0], [1.0]], atol=1e-12)


def test_touching_normal_is_defined(tmp_path: Path, box_object: ObjectModel) -> None:
    """d = 0 exactly (the block's face on the top face): the normal comes from coal, still +z."""
    probe = probe_hand(tmp_path, (0.0, 0.0, 0.0))
    X_PO = fr.pose(np.eye(3), (0.02, 0.0, 0.0))
    cands = contacts_from_gjk(probe, probe.new_workspace(), box_object, X_PO,
                              np.array([HALF + BLOCK]))
    assert len(cands) == 1 and abs(cands.distance_m[0]) < 1e-9
    np.testing.assert_allclose(cands.normal_P[0], [0.0, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(cands.normal_P[0]), 1.0, atol=1e-12)


def test_far_and_max_distance(tmp_path: Path, box_object: ObjectModel) -> None:
    probe = probe_hand(tmp_path, (0.0, 0.0, 0.0))
    ws = probe.new_workspace()
    X_PO = fr.pose(np.eye(3), (0, 0, -HALF))
    q_at = lambda gap: np.array([gap + BLOCK])  # noqa: E731
    assert len(contacts_from_gjk(probe, ws, box_object, X_PO, q_at(0.3))) == 0
    assert len(contacts_from_gjk(probe, ws, box_object, X_PO, q_at(0.011))) == 0
    assert len(contacts_from_gjk(probe, ws, box_object, X_PO, q_at(0.009))) == 1
    assert len(contacts_from_gjk(probe, ws, box_object, X_PO, q_at(0.011),
                                 max_distance_m=0.02)) == 1
    assert len(broad_phase(probe, box_object, probe.link_poses(q_at(0.3), ws), X_PO, 0.01)[0]) == 0


def test_link_touching_two_pieces_keeps_its_deepest(tmp_path: Path,
                                                    box_object: ObjectModel) -> None:
    """The cube straddles the two pieces, tilted so that it dips deeper into piece 0."""
    probe = probe_hand(tmp_path, (0.0, -0.15, 0.0))
    X_PO = fr.pose(np.eye(3), (0.0, 0.0, -HALF))
    q = np.array([0.009])
    ws = probe.new_workspace()
    cands = contacts_from_gjk(probe, ws, box_object, X_PO, q)
    X_PF = probe.link_poses(q, ws)[0]
    near0, near1 = (link_object_distance(probe, 0, X_PF, box_object, X_PO, [k]) for k in (0, 1))
    assert near0 is not None and near1 is not None
    assert near0.distance_m < near1.distance_m < 0.0  # both penetrate
    assert len(cands) == 1 and cands.piece_index[0] == 0
    assert cands.distance_m[0] == pytest.approx(near0.distance_m, abs=1e-12)


# --------------------------------------------------------------------------------------------
# The project hand and objects
# --------------------------------------------------------------------------------------------

def _brute_force(hand: HandModel, obj: ObjectModel, X_PO: np.ndarray, q: np.ndarray,
                 max_d: float) -> dict[int, tuple]:
    ws = hand.new_workspace()
    X_PF = hand.link_poses(q, ws)
    out = {}
    for li in range(len(hand.links)):
        p = link_object_distance(hand, li, X_PF[li], obj, X_PO)
        assert p is not None
        if p.distance_m < max_d:
            out[li] = (p.piece, p.distance_m, p.c_o_P, p.c_f_P, p.normal_P)
    return out


@pytest.mark.parametrize("name", ["shampoo", "ketchup"])
def test_broad_phase_drops_nothing(hand: HandModel, name: str) -> None:
    obj = ObjectModel.load(name)
    q0, X0 = grid_touching_state(hand, obj)
    rng = np.random.default_rng(7)
    ws = hand.new_workspace()
    seen = {"penetrating": 0, "separated": 0}
    for _ in range(25):
        q = np.clip(q0 + rng.normal(0.0, 0.15, hand.nq), hand.q_lower, hand.q_upper)
        X = fr.retract(X0, np.concatenate([rng.normal(0, 0.015, 3), rng.normal(0, 0.15, 3)]))
        cands = contacts_from_gjk(hand, ws, obj, X, q, max_distance_m=0.01)
        ref = _brute_force(hand, obj, X, q, 0.01)
        assert sorted(cands.link_index.tolist()) == sorted(ref)
        for i, li in enumerate(cands.link_index.tolist()):
            piece, d, c_o, c_f, n = ref[li]
            assert cands.distance_m[i] == pytest.approx(d, abs=1e-9)
            if cands.piece_index[i] == piece:
                np.testing.assert_allclose(cands.c_o_P[i], c_o, atol=1e-8)
                np.testing.assert_allclose(cands.c_f_P[i], c_f, atol=1e-8)
                np.testing.assert_allclose(cands.normal_P[i], n, atol=1e-6)
        seen["penetrating"] += int(np.sum(cands.distance_m < 0))
        seen["separated"] += int(np.sum(cands.distance_m >= 0))
    assert seen["penetrating"] >= 10 and seen["separated"] >= 10, seen


def test_points_normal_and_sign_on_the_hand(hand: HandModel, shampoo: ObjectModel,
                                            grasp: tuple[np.ndarray, np.ndarray]) -> None:
    """On the real hand and object: c_o on the piece's surface, c_f - c_o = d n, and translating
    the link by -d n (plus a little) just separates it from that piece: the minimal displacement."""
    q, X0 = grasp
    ws = hand.new_workspace()
    rng = np.random.default_rng(5)
    signs, exact = [], []
    for _ in range(4):  # the grasp, moved by a few mm: penetrating and separated links
        X_PO = fr.retract(X0, np.concatenate([rng.normal(0, 0.004, 3), rng.normal(0, 0.03, 3)]))
        cands = contacts_from_gjk(hand, ws, shampoo, X_PO, q)
        np.testing.assert_allclose(np.linalg.norm(cands.normal_P, axis=1), 1.0, atol=1e-9)
        np.testing.assert_allclose(cands.c_f_P - cands.c_o_P,
                                   cands.distance_m[:, None] * cands.normal_P, atol=1e-9)
        X_PF = hand.link_poses(q, ws)
        X_OP = fr.inverse(X_PO)
        for i, li in enumerate(cands.link_index.tolist()):
            k, d, n = int(cands.piece_index[i]), float(cands.distance_m[i]), cands.normal_P[i]
            piece = shampoo.pieces[k]
            c_o_O = fr.transform_points(X_OP, cands.c_o_P[i:i + 1])[0]
            assert abs(np.max(piece.plane_normals @ c_o_O - piece.plane_offsets)) < 1e-6
            # Moved by (extra - d) n the link is `extra` from the piece along n: apart by at
            # most `extra` (> 0), or overlapping by at most -extra (< 0); exactly that for
            # vertex-face pairs, less where another direction is shorter.
            for extra in (2e-4, -2e-4):
                shifted = fr.pose(np.eye(3), (extra - d) * n) @ X_PF[li]
                near = link_object_distance(hand, li, shifted, shampoo, X_PO, [k])
                assert near is not None
                after = near.distance_m
                assert 0.0 < after / extra < 1.0 + 1e-3, (li, d, extra, after)
                exact.append(abs(after - extra) < 2e-5)
            signs.append(d < 0)
    assert sum(signs) >= 5 and len(signs) - sum(signs) >= 3, signs
    assert np.mean(exact) > 0.7, exact


def test_jacobian_matches_finite_differences(hand: HandModel, shampoo: ObjectModel,
                                             grasp: tuple[np.ndarray, np.ndarray]) -> None:
    """J against central differences of the forward kinematics of the point fixed on the link."""
    q, X_PO = grasp
    ws = hand.new_workspace()
    cands = contacts_from_gjk(hand, ws, shampoo, X_PO, q)
    assert len(cands) >= 3
    X_PF = hand.link_poses(q, ws)
    eps = 1e-6
    moving = 0
    for i, li in enumerate(cands.link_index.tolist()):
        c_F = fr.transform_points(fr.inverse(X_PF[li]), cands.c_f_P[i:i + 1])
        fd = np.zeros((3, hand.nq))
        for j in range(hand.nq):
            dq = np.zeros(hand.nq)
            dq[j] = eps
            plus = fr.transform_points(hand.link_poses(q + dq, ws)[li], c_F)[0]
            minus = fr.transform_points(hand.link_poses(q - dq, ws)[li], c_F)[0]
            fd[:, j] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(cands.J[i], fd, atol=1e-8)
        moving += int(np.abs(fd).max() > 1e-3)  # not the palm: some joint moves the point
    assert moving >= 3


def test_grasp_matrix_rows_against_rigid_motion() -> None:
    rng = np.random.default_rng(3)
    X = fr.pose(fr.so3_exp(rng.normal(size=3)), rng.normal(size=3) * 0.1)
    c_O = rng.normal(size=(4, 3)) * 0.05
    c_P = fr.transform_points(X, c_O)
    G_T = grasp_matrix_rows(c_P, X[:3, 3])
    assert G_T.shape == (12, 6)
    eps = 1e-6
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = eps
        fd = (fr.transform_points(fr.retract(X, dx), c_O)
              - fr.transform_points(fr.retract(X, -dx), c_O)) / (2 * eps)
        np.testing.assert_allclose(G_T[:, k], fd.ravel(), atol=1e-9)


def test_normal_part_of_h_matches_ekf_rows(hand: HandModel, shampoo: ObjectModel,
                                           grasp: tuple[np.ndarray, np.ndarray]) -> None:
    """h = c_f - c_o. Its normal part n.h = d changes to first order by the normal motion of the
    points fixed on each body (the witness points slide, but that is second order), so
    ``dd = n . (-G^T dx + J dq)``; with the EKF's bias (q = q_meas - b), ``dq = -db``. The
    tangential part of h is not smooth (it is zero, while c_f and c_o jump across features).

    The links are tessellated rounded hulls, so d is smooth only piecewise, with kinks about every
    1e-5 m or rad where the supporting facet changes: with a 1e-7 step, nearly every central
    difference matches; at a kink the prediction is the one-sided derivative of the active facet.
    """
    q0, X0 = grasp
    rng = np.random.default_rng(11)
    ws = hand.new_workspace()
    eps = 1e-7
    central, checked = 0, 0
    for _ in range(6):
        q_meas = np.clip(q0 + rng.normal(0.0, 0.05, hand.nq), hand.q_lower, hand.q_upper)
        b = rng.normal(0.0, 0.01, hand.nq)
        X = fr.retract(X0, np.concatenate([rng.normal(0, 0.003, 3), rng.normal(0, 0.05, 3)]))
        base = contacts_from_gjk(hand, ws, shampoo, X, q_meas - b)
        pen = np.flatnonzero(base.distance_m < -1e-4)
        G_T = grasp_matrix_rows(base.c_o_P, X[:3, 3]).reshape(-1, 3, 6)
        # Object only, bias only, both: each term of H checked on its own.
        for wx, wb in ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
            dx, db = wx * rng.normal(size=6), wb * rng.normal(size=hand.nq)
            scale = eps / np.linalg.norm(np.concatenate([dx, db]))
            dx, db = dx * scale, db * scale
            d_at = {}
            for sgn in (1.0, -1.0):
                c = contacts_from_gjk(hand, ws, shampoo, fr.retract(X, sgn * dx),
                                      q_meas - b - sgn * db)
                d_at[sgn] = dict(zip(c.link_index.tolist(), c.distance_m.tolist(), strict=True))
            for i in pen:
                li, d0 = int(base.link_index[i]), float(base.distance_m[i])
                pred = base.normal_P[i] @ (-G_T[i] @ dx - base.J[i] @ db)
                tol = 1e-3 * eps
                fwd, bwd = d_at[1.0][li] - d0, d0 - d_at[-1.0][li]
                assert min(abs(fwd - pred), abs(bwd - pred)) < tol, (li, wx, wb, fwd, bwd, pred)
                central += abs(0.5 * (fwd + bwd) - pred) < tol
                checked += 1
    assert checked >= 30 and central >= 0.9 * checked, (central, checked)


def test_candidates_container_and_messages(hand: HandModel, shampoo: ObjectModel,
                                           grasp: tuple[np.ndarray, np.ndarray]) -> None:
    q, X_PO = grasp
    core = KinematicsCore(hand, shampoo)
    cands = core.candidates(X_PO, q)
    assert len(cands) >= 3 and cands.nq == hand.nq
    with pytest.raises(ValueError):
        cands.c_f_P[0, 0] = 1.0  # read-only
    sub = cands.select(cands.distance_m < 0)
    assert 0 < len(sub) < len(cands) + 1 and np.all(sub.distance_m < 0)
    assert sub.J.shape == (len(sub), 3, hand.nq)
    msg = core.contacts(X_PO, q, stamp_ns=123, seq=4)
    back = messages.decode(messages.ContactSet, messages.encode(msg))
    assert back.nq == hand.nq and len(back.contacts) == len(cands)
    again = ContactCandidates.from_messages(back.contacts, hand)
    for name in ("link_index", "piece_index", "c_o_P", "c_f_P", "normal_P", "distance_m", "J"):
        np.testing.assert_array_equal(getattr(again, name), getattr(cands, name))
    assert back.contacts[0].link == hand.links[int(cands.link_index[0])].name
    empty = ContactCandidates.empty(hand.nq)
    assert len(empty) == 0 and empty.select(np.zeros(0, bool)).J.shape == (0, 3, hand.nq)


def test_kinematics_core_rejects_bad_input(hand: HandModel, shampoo: ObjectModel) -> None:
    core = KinematicsCore(hand, shampoo)
    good_q = np.zeros(hand.nq)
    with pytest.raises(ValueError):
        core.candidates(np.full((4, 4), np.nan), good_q)
    with pytest.raises(ValueError):
        core.candidates(np.eye(4), np.zeros(hand.nq + 1))
    with pytest.raises(ValueError):
        core.candidates(np.diag([2.0, 1.0, 1.0, 1.0]), good_q)
    bad_q = good_q.copy()
    bad_q[3] = np.inf
    with pytest.raises(ValueError):
        core.contacts(np.eye(4), bad_q, 0, 0)


def test_cost_grows_with_near_pairs_not_all_pairs(hand: HandModel,
                                                  shampoo: ObjectModel) -> None:
    """With the object out of reach no pair reaches coal; at a grasp only near pairs do. Counted
    in coal distance queries, not timed (speed is measured by ``graspstate bench``)."""
    import coal

    assert len(shampoo.pieces) >= 10 and hand.nq == 16
    q, X_PO = grid_touching_state(hand, shampoo)
    out = bench_contacts(hand, shampoo, n=1, q_rad=q, X_PO=X_PO)
    assert out["near_pairs"] >= 5 and out["contacts"] >= 3 and out["far_near_pairs"] == 0
    assert out["near_pairs"] < 0.5 * out["links"] * out["pieces"]
    X_far = X_PO.copy()
    X_far[:3, 3] += [1.0, 0.0, 0.0]
    calls = []
    real = coal.distance

    def counting(*args: object) -> float:
        calls.append(1)
        return real(*args)

    def queries(X: np.ndarray) -> int:
        """coal queries of one call on a cold workspace (run in a fresh thread: cold tables)."""
        n0 = len(calls)
        coal.distance = counting
        try:
            contacts_from_gjk(hand, hand.new_workspace(), shampoo, X, q)
        finally:
            coal.distance = real
        return len(calls) - n0

    n_far = _in_fresh_thread(lambda: queries(X_far))
    n_near = _in_fresh_thread(lambda: queries(X_PO))
    assert n_far == 0 and 0 < n_near < 0.5 * out["all_pairs"], (n_far, n_near, out)


T = TypeVar("T")


def _in_fresh_thread(fn: Callable[[], T]) -> T:
    """``fn()`` run in a new thread: its per-thread tables (and remembered distances) are new."""
    import threading
    out: list[T] = []
    th = threading.Thread(target=lambda: out.append(fn()))
    th.start()
    th.join()
    return out[0]


def test_remembered_distances_never_change_the_result(hand: HandModel,
                                                      shampoo: ObjectModel) -> None:
    """The second lower bound (last distance minus the motion since) only skips pairs: along a
    slow trajectory and after jumps, a warm table gives the cold table's and brute force's
    answer, and at a repeated state it queries coal once per candidate link."""
    import coal

    q0, X0 = grid_touching_state(hand, shampoo)
    rng = np.random.default_rng(21)
    states = []
    for k in range(30):  # slow motion, then three jumps (stale memories)
        q = np.clip(q0 + 0.02 * np.sin(0.3 * k) + rng.normal(0, 1e-3, hand.nq),
                    hand.q_lower, hand.q_upper)
        states.append((q, fr.retract(X0, np.r_[rng.normal(0, 3e-4, 3), rng.normal(0, 3e-3, 3)])))
    for _ in range(3):
        states.append((np.clip(q0 + rng.normal(0, 0.15, hand.nq), hand.q_lower, hand.q_upper),
                       fr.retract(X0, np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.1, 3)])))

    def run_all() -> list[ContactCandidates]:
        ws = hand.new_workspace()
        return [contacts_from_gjk(hand, ws, shampoo, X, q) for q, X in states]

    warm = _in_fresh_thread(run_all)
    for i, (q, X) in enumerate(states):
        def cold_run(q: np.ndarray = q, X: np.ndarray = X) -> ContactCandidates:
            return contacts_from_gjk(hand, hand.new_workspace(), shampoo, X, q)

        cold = _in_fresh_thread(cold_run)
        for name in ("link_index", "piece_index", "distance_m", "c_o_P", "c_f_P", "normal_P",
                     "J"):
            np.testing.assert_array_equal(getattr(warm[i], name), getattr(cold, name))
        if i % 8 == 0 or i >= 30:
            ref = _brute_force(hand, shampoo, X, q, 0.01)
            assert sorted(warm[i].link_index.tolist()) == sorted(ref)

    calls = []
    real = coal.distance

    def counting(*args: object) -> float:
        calls.append(1)
        return real(*args)

    def twice() -> tuple[int, int, int]:
        ws = hand.new_workspace()
        coal.distance = counting
        try:
            first = len(contacts_from_gjk(hand, ws, shampoo, X0, q0))
            n_first = len(calls)
            contacts_from_gjk(hand, ws, shampoo, X0, q0)
        finally:
            coal.distance = real
        return first, n_first, len(calls) - n_first

    n_cands, n_cold, n_warm = _in_fresh_thread(twice)
    assert n_warm == n_cands < n_cold, (n_cands, n_cold, n_warm)


@pytest.mark.parametrize("touch", [0.0, 0.002])
def test_kept_candidates_are_those_the_stages_use(hand: HandModel, shampoo: ObjectModel,
                                                  touch: float) -> None:
    """``Keep.FINGER_NEAREST`` gives exactly, bit for bit, the candidates of ``Keep.ALL`` that
    the torque stage sees (touching, and per finger the nearest other), ``Keep.TOUCHING`` the
    touching ones, at states around a grasp; each policy on its own thread (its own pair
    table), so that the coal queries it needs along the same states compare."""
    import coal

    q0, X0 = grid_touching_state(hand, shampoo)
    fingers = finger_chains(hand)
    rng = np.random.default_rng(5)
    states = [(np.clip(q0 + rng.normal(0, 0.05, hand.nq), hand.q_lower, hand.q_upper),
               fr.retract(X0, np.r_[rng.normal(0, 0.004, 3), rng.normal(0, 0.05, 3)]))
              for _ in range(40)]
    real = coal.distance

    def run(keep: Keep) -> tuple[list[ContactCandidates], int]:
        calls = [0]

        def counting(*args: object) -> float:
            calls[0] += 1
            return real(*args)

        ws = hand.new_workspace()
        coal.distance = counting
        try:
            out = [contacts_from_gjk(hand, ws, shampoo, X, q, keep=keep, fingers=fingers,
                                     touch_distance_m=touch) for q, X in states]
        finally:
            coal.distance = real
        return out, calls[0]

    got = {keep: _in_fresh_thread(functools.partial(run, keep)) for keep in Keep}
    for i, everything in enumerate(got[Keep.ALL][0]):
        d = np.asarray(everything.distance_m)
        for keep, want in ((Keep.FINGER_NEAREST,
                            everything.select(torque_candidate_mask(everything, fingers, touch))),
                           (Keep.TOUCHING, everything.select(d < touch))):
            for name in ("link_index", "piece_index", "distance_m", "c_o_P", "c_f_P",
                         "normal_P", "J"):
                np.testing.assert_array_equal(getattr(got[keep][0][i], name),
                                              getattr(want, name), err_msg=f"{keep}: {name}")
    sizes = {keep: sum(len(c) for c in out) for keep, (out, _) in got.items()}
    calls = {keep: n for keep, (_, n) in got.items()}
    assert 0 < sizes[Keep.TOUCHING] < sizes[Keep.FINGER_NEAREST] < sizes[Keep.ALL], sizes
    assert calls[Keep.TOUCHING] < calls[Keep.FINGER_NEAREST] < calls[Keep.ALL], calls


def test_finger_nearest_needs_the_fingers(hand: HandModel, shampoo: ObjectModel) -> None:
    q0, X0 = grid_touching_state(hand, shampoo)
    with pytest.raises(ValueError, match="fingers"):
        contacts_from_gjk(hand, hand.new_workspace(), shampoo, X0, q0, keep=Keep.FINGER_NEAREST)


def test_the_query_names_every_keep() -> None:
    assert messages.CANDIDATE_KEEP == tuple(k.value for k in Keep)
