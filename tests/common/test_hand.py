"""The hand model: generated URDF, pinocchio/coal loader, point Jacobians, MuJoCo agreement.

Every model check runs on the project hand and on a test gripper written by the same generator
(a continuous and two prismatic joints, a fixed link, primitive and scaled-mesh collisions), so
nothing hand-specific can hide in ``HandModel``.
"""

from __future__ import annotations

import os
from pathlib import Path

import coal
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from graspstate.common.frames import (
    inverse,
    matrix_from_quat_wxyz,
    matrix_from_rpy,
    pose,
    pose_error,
    transform_points,
)
from graspstate.common.models import make_hand, make_tripod
from graspstate.common.models.hand import (
    DEFAULT_HAND_URDF,
    HandModel,
    LinkGeometry,
    UrdfError,
    check_urdf,
    hand_model_id,
    resolve_hand_urdf,
    shipped_hand_names,
    shipped_hand_urdf,
)

FLEX = ("mcp", "pip", "dip")
FINGERS = ("index", "middle", "ring")
THUMB = ("thumb_cmc_rot", "thumb_cmc_flex", "thumb_mcp", "thumb_ip")


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return HandModel.from_urdf(DEFAULT_HAND_URDF)


@pytest.fixture(scope="module")
def gripper(tmp_path_factory: pytest.TempPathFactory) -> HandModel:
    return HandModel.from_urdf(make_hand.write_gripper_urdf(tmp_path_factory.mktemp("gripper")))


@pytest.fixture(scope="module")
def tripod() -> HandModel:
    urdf = shipped_hand_urdf("tripod3")
    assert urdf is not None
    return HandModel.from_urdf(urdf)


@pytest.fixture(params=["hand", "gripper", "tripod"])
def model(request: pytest.FixtureRequest) -> HandModel:
    return request.getfixturevalue(request.param)


def random_q(m: HandModel, rng: np.random.Generator) -> np.ndarray:
    """Uniform within the joint limits (continuous joints: within +-pi)."""
    lo = np.where(np.isfinite(m.q_lower), m.q_lower, -np.pi)
    hi = np.where(np.isfinite(m.q_upper), m.q_upper, np.pi)
    return lo + rng.random(m.nq) * (hi - lo)


def signed_distance(m: HandModel, X_PF: np.ndarray, a: int, b: int) -> float:
    """Smallest coal signed distance (m) between the shapes of links a and b."""
    best = np.inf
    for sa, Xa in zip(m.links[a].shapes, X_PF[a] @ m.links[a].X_FS, strict=True):
        for sb, Xb in zip(m.links[b].shapes, X_PF[b] @ m.links[b].X_FS, strict=True):
            d = coal.distance(sa, coal.Transform3s(Xa[:3, :3], Xa[:3, 3]),
                              sb, coal.Transform3s(Xb[:3, :3], Xb[:3, 3]),
                              coal.DistanceRequest(), coal.DistanceResult())
            best = min(best, d)
    return float(best)


def q_of(m: HandModel, **values: float) -> np.ndarray:
    q = np.zeros(m.nq)
    for name, v in values.items():
        q[m.joint_names.index(name)] = v
    return q


# --- the generator -----------------------------------------------------------------------------

def test_generated_files_are_current_and_deterministic(tmp_path: Path) -> None:
    out = make_hand.write_hand_urdf(tmp_path)
    shipped = DEFAULT_HAND_URDF.parent
    new = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    old = sorted(p.relative_to(shipped) for p in shipped.rglob("*") if p.is_file())
    assert new == old, "rerun python -m graspstate.common.models.make_hand"
    for rel in new:
        assert (tmp_path / rel).read_bytes() == (shipped / rel).read_bytes(), f"{rel} is stale"
    assert out.name == DEFAULT_HAND_URDF.name


def test_tripod_files_are_current_and_deterministic(tmp_path: Path) -> None:
    out = make_tripod.write_tripod_urdf(tmp_path)
    shipped = make_tripod.OUT_DIR
    new = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    old = sorted(p.relative_to(shipped) for p in shipped.rglob("*") if p.is_file())
    assert new == old, "rerun python -m graspstate.common.models.make_tripod"
    for rel in new:
        assert (tmp_path / rel).read_bytes() == (shipped / rel).read_bytes(), f"{rel} is stale"
    assert out.name == "tripod3.urdf"


def test_meshes_are_small_convex_and_relative() -> None:
    text = DEFAULT_HAND_URDF.read_text()
    assert 'filename="meshes/' in text and "package://" not in text
    for obj in (DEFAULT_HAND_URDF.parent / "meshes").glob("*.obj"):
        v = np.array([[float(t) for t in ln.split()[1:]] for ln in obj.read_text().splitlines()
                      if ln.startswith("v ")])
        assert 8 <= len(v) <= 300, obj.name
        hull = coal.Convex.convexHull(_vec3s(v), False, None)
        assert hull.num_points == len(v), f"{obj.name} is not convex"


def _vec3s(points: np.ndarray) -> coal.StdVec_Vec3s:
    vec = coal.StdVec_Vec3s()
    for p in points:
        vec.append(p)
    return vec


# --- the hand ----------------------------------------------------------------------------------

def test_hand_layout(hand: HandModel) -> None:
    assert hand.nq == 16 and len(hand.joint_names) == 16
    assert {n.split("_")[0] for n in hand.joint_names} == {"thumb", *FINGERS}
    assert hand.links[0].name == "palm"
    model = hand.pin_model
    bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    assert sorted(lk.name for lk in hand.links) == sorted(bodies), "a link without geometry"
    assert np.all(hand.q_lower < hand.q_upper)
    assert np.all((hand.effort_limit >= 2.0) & (hand.effort_limit <= 5.0))
    with pytest.raises(ValueError):
        hand.q_lower[0] = 1.0
    with pytest.raises(AttributeError):
        hand.nq = 3


def test_hand_sizes(hand: HandModel) -> None:
    palm = hand.links[0].vertices_F[0]
    np.testing.assert_allclose(np.ptp(palm, axis=0), [0.090, 0.085, 0.025], atol=1e-6)
    np.testing.assert_allclose(palm.mean(axis=0), 0.0, atol=1e-3)  # origin at the palm centre
    for f in FINGERS:
        lengths = [np.ptp(hand.links[hand.link_index(f"{f}_{s}")].vertices_F[0][:, 0]) + 0.001
                   for s in ("proximal", "middle", "distal")]
        np.testing.assert_allclose(lengths, [0.045, 0.028, 0.022], atol=1e-6)
        thick = np.ptp(hand.links[hand.link_index(f"{f}_middle")].vertices_F[0], axis=0)[1:]
        np.testing.assert_allclose(thick, 0.018, atol=1e-6)


def test_links_clear_of_the_palm_at_zero(hand: HandModel) -> None:
    X = hand.link_poses(np.zeros(hand.nq), hand.new_workspace())
    d = [signed_distance(hand, X, 0, i) for i in range(1, len(hand.links))]
    assert min(d) > -0.0005, dict(zip([lk.name for lk in hand.links[1:]], d, strict=True))


def _fingertip_P(hand: HandModel, X: np.ndarray, digit: str) -> np.ndarray:
    i = hand.link_index(f"{digit}_distal")
    v = hand.links[i].vertices_F[0]
    return transform_points(X[i], v[np.argmax(v[:, 0])][None])[0]


def test_fist_puts_fingertips_over_the_palm(hand: HandModel) -> None:
    ws = hand.new_workspace()
    flat = {_fingertip_P(hand, hand.link_poses(np.zeros(16), ws), f)[2] for f in FINGERS}
    assert max(abs(z) for z in flat) < 1e-3  # straight fingers lie in the palm plane
    fist = q_of(hand, **{f"{f}_{j}": 0.9 * hand.q_upper[hand.joint_names.index(f"{f}_{j}")]
                         for f in FINGERS for j in FLEX})
    X = hand.link_poses(fist, ws)
    for f in FINGERS:
        tip = _fingertip_P(hand, X, f)
        assert tip[2] > 0.0125 + 0.005, (f, tip)  # on the inner (+z) side of the palm
        assert -0.045 < tip[0] < 0.06, (f, tip)  # folded back over the palm


def _domes(hand: HandModel, digit: str, joints: list[str], n: int, rng: np.random.Generator
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Random configurations of one digit: their q, and the centre of the distal link's tip dome
    and its pad normal (link +z) in P, (n, 6); and the dome radius (m)."""
    idx = [hand.joint_names.index(j) for j in joints]
    link = hand.link_index(f"{digit}_distal")
    v = hand.links[link].vertices_F[0]
    r = float(v[:, 2].max())
    c_F = np.array([v[:, 0].max() - r, 0.0, 0.0])
    Q = hand.q_lower[idx] + rng.random((n, len(idx))) * (hand.q_upper[idx] - hand.q_lower[idx])
    ws = hand.new_workspace()
    out = np.empty((n, 6))
    for k, s in enumerate(Q):
        q = np.zeros(hand.nq)
        q[idx] = s
        X = hand.link_poses(q, ws)[link]
        out[k] = np.r_[X[:3, :3] @ c_F + X[:3, 3], X[:3, 2]]
    return Q, out, r


@pytest.mark.parametrize("finger", ["index", "middle"])
def test_thumb_opposes_finger_for_a_pen(hand: HandModel, finger: str) -> None:
    """A 1 cm pen held between the thumb tip and the finger tip: the two domes touch the pen on
    opposite sides (pads facing, 45 deg at most off), above the palm, without any link collision."""
    rng = np.random.default_rng(7)
    pen_r = 0.005
    fj = [f"{finger}_{j}" for j in ("abd", *FLEX)]
    Qt, Dt, rt = _domes(hand, "thumb", list(THUMB), 3000, rng)
    Qf, Df, rf = _domes(hand, finger, fj, 3000, rng)
    reach = rt + rf + 2 * pen_r
    tree = cKDTree(Df[:, :3])
    ws = hand.new_workspace()
    links = [i for i, lk in enumerate(hand.links) if lk.name.startswith(("thumb", finger, "palm"))]
    parent = {hand.link_index(n): hand.link_index(p) for n, p in _tree(hand)}
    found = 0
    for i, near in enumerate(tree.query_ball_point(Dt[:, :3], reach + 0.001)):
        for j in near:
            u = Df[j, :3] - Dt[i, :3]
            if abs(np.linalg.norm(u) - reach) > 0.001:
                continue
            u /= np.linalg.norm(u)
            pen = Dt[i, :3] + u * (rt + pen_r)
            if pen[2] < 0.025 or u @ Dt[i, 3:] < 0.7 or -u @ Df[j, 3:] < 0.7:
                continue
            q = np.zeros(hand.nq)
            q[[hand.joint_names.index(n) for n in THUMB]] = Qt[i]
            q[[hand.joint_names.index(n) for n in fj]] = Qf[j]
            X = hand.link_poses(q, ws)
            clear = all(signed_distance(hand, X, a, b) > 0.0 for a in links for b in links
                        if a < b and parent.get(b) != a and parent.get(a) != b)
            found += clear
        if found >= 3:
            break
    assert found >= 3


def _tree(hand: HandModel) -> list[tuple[str, str]]:
    """(child, parent) link names from pinocchio's frame tree."""
    model = hand.pin_model
    out = []
    for f in model.frames:
        if f.type == pin.FrameType.BODY and f.parentJoint > 0:
            parents = [g.name for g in model.frames if g.type == pin.FrameType.BODY and
                       g.parentJoint == model.parents[f.parentJoint]]
            out.append((f.name, parents[0]))
    return out


def test_power_grasp_of_a_bottle(hand: HandModel) -> None:
    """A 65 mm bottle on the palm: finger middle and distal links, the thumb's distal and proximal
    links and the palm all touch it, nothing penetrates it, and the thumb pushes against the
    fingers (its contact normal opposes their mean)."""
    radius = 0.0325
    cyl = coal.Cylinder(radius, 0.2)
    ws = hand.new_workspace()
    touch = [hand.link_index(f"{f}_{s}") for f in FINGERS for s in ("middle", "distal")]
    touch += [hand.link_index("thumb_distal"), hand.link_index("thumb_proximal"), 0]
    others = [i for i in range(len(hand.links)) if i not in touch]

    def contacts(s: np.ndarray) -> tuple[list[float], list[np.ndarray]]:
        X = hand.link_poses(s[:-3], ws)
        c = np.array([s[-3], 0.0, s[-2]])
        R = matrix_from_rpy([np.pi / 2, 0.0, s[-1]])  # cylinder axis (its z) along P's y, yawed
        d, n = [], []
        for i in range(len(hand.links)):
            T = X[i] @ hand.links[i].X_FS[0]
            res = coal.DistanceResult()
            d.append(coal.distance(hand.links[i].shapes[0], coal.Transform3s(T[:3, :3], T[:3, 3]),
                                   cyl, coal.Transform3s(R, c), coal.DistanceRequest(), res))
            v = res.getNearestPoint2() - c
            v -= (v @ R[:, 2]) * R[:, 2]
            n.append(-v / max(np.linalg.norm(v), 1e-9))
        return d, n

    def residual(s: np.ndarray) -> np.ndarray:
        d, n = contacts(s)
        fingers = np.mean([n[i] for i in touch[:6]], axis=0)
        oppose = n[touch[6]] @ fingers / np.linalg.norm(fingers)
        return np.r_[[d[i] for i in touch], [3 * min(0.0, d[i] - 5e-4) for i in others],
                     0.05 * max(0.0, oppose + 0.6)]

    lo = np.r_[hand.q_lower, -0.02, 0.0125 + radius - 0.002, -0.6]
    hi = np.r_[hand.q_upper, 0.06, 0.0125 + radius + 0.03, 0.6]
    rng = np.random.default_rng(3)
    best = min((least_squares(residual, lo + rng.random(len(lo)) * (hi - lo), bounds=(lo, hi))
                for _ in range(6)), key=lambda r: r.cost)
    d, n = contacts(best.x)
    assert max(abs(d[i]) for i in touch) < 5e-4
    assert min(d[i] for i in others) > 0.0
    fingers = np.mean([n[i] for i in touch[:6]], axis=0)
    assert n[touch[6]] @ fingers / np.linalg.norm(fingers) < -0.5


# --- any URDF: the hand and the gripper ---------------------------------------------------------

def test_point_jacobian_matches_finite_differences(model: HandModel) -> None:
    rng = np.random.default_rng(1)
    ws, ws_fd = model.new_workspace(), model.new_workspace()
    h = 1e-6
    largest = 0.0
    for _ in range(12):
        X = model.link_poses(q := random_q(model, rng), ws)
        i = int(rng.integers(len(model.links)))
        p_F = model.links[i].center_F + rng.normal(size=3) * model.links[i].radius_m
        p_P = transform_points(X[i], p_F[None])[0]
        J = model.point_jacobian(ws, i, p_P)
        assert J.shape == (3, model.nq)
        J_fd = np.empty_like(J)
        for k in range(model.nq):
            dq = np.zeros(model.nq)
            dq[k] = h
            plus = transform_points(model.link_poses(q + dq, ws_fd)[i], p_F[None])[0]
            minus = transform_points(model.link_poses(q - dq, ws_fd)[i], p_F[None])[0]
            J_fd[:, k] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)
        largest = max(largest, np.abs(J).max())
    assert largest > 1e-2  # not trivially zero (the root link's rows are)


def _mujoco_link_poses(urdf: Path, m: HandModel, qs: list[np.ndarray]) -> list[np.ndarray]:
    """X_PF of every entry of ``m.links`` from MuJoCo's importer of the same URDF (body frames,
    xpos/xquat, relative to the root link's body)."""
    spec = mujoco.MjSpec.from_file(str(urdf))
    mj = spec.compile()
    data = mujoco.MjData(mj)
    mj_joints = {mj.joint(i).name for i in range(mj.njnt)}
    assert mj_joints == set(m.joint_names)
    root = m.pin_model.frames[1].name  # the root link's BODY frame follows "universe"
    out = []
    for q in qs:
        for name, v in zip(m.joint_names, q, strict=True):
            data.qpos[mj.joint(name).qposadr[0]] = v
        mujoco.mj_kinematics(mj, data)

        def X_W(body: str) -> np.ndarray:
            b = mj.body(body).id
            return pose(matrix_from_quat_wxyz(data.xquat[b]), data.xpos[b])

        X_WP_inv = inverse(X_W(root))
        out.append(np.stack([X_WP_inv @ X_W(lk.name) for lk in m.links]))
    return out


def test_mujoco_and_pinocchio_agree(model: HandModel) -> None:
    rng = np.random.default_rng(2)
    qs = [random_q(model, rng) for _ in range(20)]
    ws = model.new_workspace()
    for q, X_mj in zip(qs, _mujoco_link_poses(model.urdf_path, model, qs), strict=True):
        X = model.link_poses(q, ws)
        for a, b in zip(X, X_mj, strict=True):
            dp, dth = pose_error(a, b)
            assert dp <= 1e-6 and dth <= 1e-6


def test_hull_vertices_follow_pinocchio_geometry_placements(model: HandModel) -> None:
    """The loader's X_FS and hull vertices, moved by link_poses, land on the mesh vertices that
    pinocchio's own geometry placements (oMg) give: an independent path through the URDF."""
    pm = model.pin_model
    gm = pin.buildGeomFromUrdf(pm, str(model.urdf_path), pin.GeometryType.COLLISION,
                               package_dirs=[str(model.urdf_path.parent)])
    gd = gm.createData()
    data = pm.createData()
    q = random_q(model, np.random.default_rng(4))
    X = model.link_poses(q, model.new_workspace())
    qp = model.pin_configuration(q)
    pin.framesForwardKinematics(pm, data, qp)
    pin.updateGeometryPlacements(pm, data, gm, gd, qp)
    by_frame: dict[int, list[tuple[coal.CollisionGeometry, np.ndarray]]] = {}
    for k, go in enumerate(gm.geometryObjects):  # the loader keeps this order within a link
        by_frame.setdefault(go.parentFrame, []).append((go.geometry, gd.oMg[k].homogeneous))
    checked = 0
    for i, lk in enumerate(model.links):
        np.testing.assert_allclose(X[i], data.oMf[lk.frame_id].homogeneous, atol=1e-12)
        for (geom, X_PS), X_FS, v in zip(by_frame[lk.frame_id], lk.X_FS, lk.vertices_F,
                                         strict=True):
            np.testing.assert_allclose(X[i] @ X_FS, X_PS, atol=1e-12)
            if isinstance(geom, coal.BVHModelBase):
                d, _ = cKDTree(transform_points(X_PS, geom.vertices())).query(
                    transform_points(X[i], v))
                assert d.max() < 1e-9, lk.name
                checked += 1
    n_mesh = sum(isinstance(go.geometry, coal.BVHModelBase) for go in gm.geometryObjects)
    assert checked == n_mesh >= len(model.links) - 3


def test_bounding_spheres_hold_every_vertex(model: HandModel) -> None:
    for lk in model.links:
        assert isinstance(lk, LinkGeometry) and len(lk.shapes) == len(lk.X_FS) > 0
        for v in lk.vertices_F:
            assert np.linalg.norm(v - lk.center_F, axis=1).max() <= lk.radius_m + 1e-12


def test_gripper_is_read_generically(gripper: HandModel) -> None:
    assert gripper.joint_names == ("roll", "left_slide", "right_slide")
    assert gripper.q_lower[0] == -np.inf and gripper.q_upper[0] == np.inf  # continuous
    np.testing.assert_allclose(gripper.effort_limit, [2.0, 40.0, 40.0])
    names = [lk.name for lk in gripper.links]
    assert "tcp" not in names and "mount" in names  # no geometry / behind a fixed joint
    assert len(gripper.links[names.index("base")].shapes) == 2  # mesh + cylinder
    carriage = gripper.links[names.index("carriage")].vertices_F[0]
    np.testing.assert_allclose(np.ptp(carriage, axis=0), [0.04, 0.06, 0.02], atol=1e-6)  # scale 2
    box = gripper.links[names.index("mount")].vertices_F[0]
    np.testing.assert_allclose(np.ptp(box, axis=0), [0.01, 0.02, 0.02], atol=1e-9)
    # The prismatic Jacobian column is the slide axis (left finger along its carriage +y).
    ws = gripper.new_workspace()
    X = gripper.link_poses(np.array([0.0, 0.01, 0.0]), ws)
    i = names.index("finger_left")
    J = gripper.point_jacobian(ws, i, X[i, :3, 3])
    np.testing.assert_allclose(J[:, 1], X[i, :3, 1], atol=1e-12)
    np.testing.assert_allclose(J[:, 2], 0.0, atol=1e-12)


def test_workspaces_are_independent(hand: HandModel) -> None:
    rng = np.random.default_rng(5)
    qa, qb = random_q(hand, rng), random_q(hand, rng)
    wa, wb = hand.new_workspace(), hand.new_workspace()
    with pytest.raises(RuntimeError):
        hand.point_jacobian(wa, 1, np.zeros(3))
    Xa = hand.link_poses(qa, wa).copy()
    Ja = hand.point_jacobian(wa, 4, Xa[4, :3, 3])
    hand.link_poses(qb, wb)
    np.testing.assert_array_equal(hand.point_jacobian(wa, 4, Xa[4, :3, 3]), Ja)
    np.testing.assert_array_equal(hand.link_poses(qa, hand.new_workspace()), Xa)
    with pytest.raises(ValueError):
        hand.link_poses(np.zeros(3), wa)


def test_point_jacobians_batch_matches_single_and_finite_differences(model: HandModel) -> None:
    """Batched Jacobians: bit for bit the per-point ones, and central differences."""
    rng = np.random.default_rng(11)
    ws, ws_fd, h = model.new_workspace(), model.new_workspace(), 1e-6
    for _ in range(4):
        X = model.link_poses(q := random_q(model, rng), ws)
        links = rng.permutation(np.repeat(np.arange(len(model.links)), 2))
        p_F = np.array([model.links[i].center_F + rng.normal(size=3) * model.links[i].radius_m
                        for i in links])
        p_P = np.einsum("nij,nj->ni", X[links, :3, :3], p_F) + X[links, :3, 3]
        J = model.point_jacobians(ws, links, p_P)
        assert J.shape == (len(links), 3, model.nq) and np.abs(J).max() > 1e-2
        np.testing.assert_array_equal(J, [model.point_jacobian(ws, int(i), p)
                                          for i, p in zip(links, p_P, strict=True)])
        J_fd = np.empty_like(J)
        for k in range(model.nq):
            dq = h * np.eye(model.nq)[k]
            Xp, Xm = model.link_poses(q + dq, ws_fd)[links], model.link_poses(q - dq, ws_fd)[links]
            dX = (Xp - Xm) / (2 * h)
            J_fd[:, :, k] = np.einsum("nij,nj->ni", dX[:, :3, :3], p_F) + dX[:, :3, 3]
        np.testing.assert_allclose(J, J_fd, atol=1e-6)
    with pytest.raises(ValueError):  # 2 links, 1 point
        model.point_jacobians(ws, [0, 1], np.zeros((1, 3)))


def _pad(hand: HandModel, X: np.ndarray, digit: str, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """A point on the distal link's domed pad, ``tilt`` rad from the pad (+z) towards the tip,
    and the outward normal there, in P."""
    i = hand.link_index(f"{digit}_distal")
    v = hand.links[i].vertices_F[0]
    r = float(v[:, 2].max())
    n_F = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    p_F = np.array([v[:, 0].max() - r, 0.0, 0.0]) + r * n_F
    return X[i, :3, :3] @ p_F + X[i, :3, 3], X[i, :3, :3] @ n_F


@pytest.mark.parametrize("finger", ["index", "middle"])
def test_thumb_pad_meets_fingertip_pad_away_from_the_palm(hand: HandModel, finger: str) -> None:
    """The thumb's CMC opposes it in front of the fingers: its pad and the finger's pad meet
    (within 2 mm, normals opposed, pads at most 60 deg towards the tips) at least 60 mm out
    from the palm's inner face (z_P = 12.5 mm), within the joint limits, clear of the palm."""
    idx = [hand.joint_names.index(n) for n in (*THUMB, *(f"{finger}_{j}" for j in ("abd", *FLEX)))]
    ws = hand.new_workspace()
    height = 0.0125 + 0.065

    def residual(s: np.ndarray) -> np.ndarray:
        q = np.zeros(hand.nq)
        q[idx] = s[:8]
        X = hand.link_poses(q, ws)
        pt, nt = _pad(hand, X, "thumb", s[8])
        pf, nf = _pad(hand, X, finger, s[9])
        return np.r_[(pt - pf) * 1e3, (nt + nf) * 5.0, min(0.0, pt[2] - height) * 1e3]

    lo = np.r_[hand.q_lower[idx], 0.0, 0.0]
    hi = np.r_[hand.q_upper[idx], np.radians(60.0), np.radians(60.0)]
    rng = np.random.default_rng(0)
    best = min((least_squares(residual, lo + rng.random(10) * (hi - lo), bounds=(lo, hi))
                for _ in range(6)), key=lambda r: r.cost)
    q = np.zeros(hand.nq)
    q[idx] = best.x[:8]
    X = hand.link_poses(q, ws)
    pt, nt = _pad(hand, X, "thumb", best.x[8])
    pf, nf = _pad(hand, X, finger, best.x[9])
    assert np.linalg.norm(pt - pf) < 0.002
    assert nt @ nf < -0.95
    assert min(pt[2], pf[2]) - 0.0125 >= 0.060, (pt, pf)
    for link in ("thumb_distal", "thumb_proximal", f"{finger}_distal", f"{finger}_middle"):
        assert signed_distance(hand, X, 0, hand.link_index(link)) > 0.0, link


# ----- a second hand, shipped hands by name, URDF errors -------------------------------------

def test_tripod_is_another_shape(tripod: HandModel, hand: HandModel) -> None:
    assert tripod.nq == 9 and set(tripod.joint_names).isdisjoint(hand.joint_names)
    assert tripod.root_link == "base_plate" and hand.root_link == "palm"
    assert tripod.leaf_links == ("f1_distal", "f2_distal", "f3_distal")
    assert set(hand.leaf_links) == {"thumb_distal", "index_distal", "middle_distal",
                                    "ring_distal"}
    assert np.all(tripod.q_lower < tripod.q_upper) and np.all(tripod.effort_limit > 0.0)


def test_shipped_hands_by_name_and_id(tmp_path: Path) -> None:
    tripod = shipped_hand_urdf("tripod3")
    assert tripod is not None and tripod.is_file()
    assert shipped_hand_names() == ("graspstate_hand", "tripod3")
    assert shipped_hand_urdf("tripod3.urdf") == tripod
    assert shipped_hand_urdf("graspstate_hand") == DEFAULT_HAND_URDF
    assert shipped_hand_urdf("nosuch") is None and shipped_hand_urdf("../tripod3") is None
    # Recordings name shipped hands by file name, others by absolute path; both resolve back.
    assert hand_model_id(tripod) == "tripod3.urdf"
    assert hand_model_id(DEFAULT_HAND_URDF) == "graspstate_hand.urdf"
    mine = tmp_path / "tripod3.urdf"  # a user's file of the same name is not the shipped one
    mine.write_text(tripod.read_text())
    assert hand_model_id(mine) == str(mine.resolve())
    assert resolve_hand_urdf(str(mine)) == mine.resolve()
    assert resolve_hand_urdf("tripod3.urdf") == tripod  # a bare name: the shipped hand
    cwd = Path.cwd()
    try:  # ... unless a command's --hand names a file there
        os.chdir(tmp_path)
        assert resolve_hand_urdf("tripod3.urdf") == tripod
        assert resolve_hand_urdf("tripod3.urdf", files_first=True) == mine.resolve()
    finally:
        os.chdir(cwd)
    assert resolve_hand_urdf("tripod3") == tripod
    assert resolve_hand_urdf("/old/install/graspstate_hand.urdf") == DEFAULT_HAND_URDF
    with pytest.raises(FileNotFoundError, match="graspstate_hand, tripod3"):
        resolve_hand_urdf("nosuch")


_BOX = '<collision><geometry><box size="0.02 0.02 0.02"/></geometry></collision>'


def _urdf(tmp_path: Path, *, base: str = _BOX, finger: str = _BOX,
          joint: str = '<limit lower="0" upper="1" effort="1" velocity="1"/>',
          kind: str = "revolute", extra: str = "") -> Path:
    """A two-link robot: ``base`` and ``finger`` (their collision elements as given), joined by
    ``j1`` of type ``kind`` with ``joint`` inside; ``extra`` appended to the robot."""
    path = tmp_path / "robot.urdf"
    path.write_text(f"""<?xml version="1.0"?>
<robot name="two">
  <link name="base">{base}</link>
  <link name="finger">{finger}</link>
  <joint name="j1" type="{kind}">
    <parent link="base"/><child link="finger"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="1 0 0"/>
    {joint}
  </joint>
  {extra}
</robot>
""")
    return path


def test_a_good_two_link_urdf_loads(tmp_path: Path) -> None:
    m = HandModel.from_urdf(_urdf(tmp_path))
    assert m.joint_names == ("j1",) and [lk.name for lk in m.links] == ["base", "finger"]
    assert m.root_link == "base" and m.leaf_links == ("finger",)


@pytest.mark.parametrize(("kwargs", "named", "what"), [
    ({"base": "", "finger": ""}, "base", "no link has collision geometry"),
    ({"joint": ""}, "joint 'j1'", "has no <limit"),
    ({"joint": '<limit effort="1" velocity="1"/>'}, "joint 'j1'", "has no <limit"),
    ({"joint": '<limit lower="0" upper="1" velocity="1"/>'}, "joint 'j1'", "has no effort"),
    ({"joint": '<limit lower="1" upper="0" effort="1" velocity="1"/>'}, "joint 'j1'",
     "lower < upper"),
    ({"kind": "floating"}, "joint 'j1'", "is floating"),
    ({"kind": "planar"}, "joint 'j1'", "is planar"),
    ({"extra": '<link name="tip">' + _BOX + '</link><joint name="j2" type="revolute">'
               '<parent link="finger"/><child link="tip"/><axis xyz="1 0 0"/>'
               '<limit lower="0" upper="1" effort="1" velocity="1"/>'
               '<mimic joint="j1" multiplier="1"/></joint>'}, "joint 'j2'", "mimic"),
    ({"finger": '<collision><geometry><mesh filename="meshes/gone.obj"/></geometry>'
                '</collision>'}, "link 'finger'", "collision mesh 'meshes/gone.obj' not found"),
    ({"finger": '<collision><geometry><mesh filename="package://nopkg/gone.stl"/>'
                '</geometry></collision>'}, "link 'finger'", "package folders searched"),
    ({"finger": '<collision><geometry><capsule radius="0.01" length="0.02"/></geometry>'
                '</collision>'}, "link 'finger'", "<capsule> is not supported"),
    ({"extra": '<joint name="j3" type="fixed"><parent link="base"/><child link="nowhere"/>'
               '</joint>'}, "joint 'j3'", "child link 'nowhere'"),
])
def test_urdf_errors_name_the_joint_or_link(tmp_path: Path, kwargs: dict[str, str], named: str,
                                            what: str) -> None:
    path = _urdf(tmp_path, **kwargs)
    for load in (check_urdf, HandModel.from_urdf):
        with pytest.raises(UrdfError) as err:
            load(path)
        assert named in str(err.value) and what in str(err.value), str(err.value)
        assert str(path) in str(err.value)


def test_a_joint_moving_no_collision_geometry_is_a_warning(tmp_path: Path) -> None:
    path = _urdf(tmp_path, finger="")
    warnings = check_urdf(path)
    assert len(warnings) == 1 and "joint 'j1'" in warnings[0]
    m = HandModel.from_urdf(path)  # still usable: its bias stays at its prior
    assert m.joint_names == ("j1",) and [lk.name for lk in m.links] == ["base"]
