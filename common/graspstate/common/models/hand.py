"""The hand model of the estimator: kinematics (pinocchio) and convex collision shapes (coal).

``HandModel`` loads any URDF; it never changes after loading (pinocchio's ``Model`` role). Every
caller that computes kinematics owns a :class:`HandWorkspace` (pinocchio's ``Data`` role), so one
model serves many threads or callers. Nothing here knows link or joint names.

Frames (see :mod:`graspstate.common.frames`): ``P`` is the URDF's root link (the palm), ``F`` a
link frame (the URDF link frame), ``S`` a collision shape's frame (the URDF ``<collision>``
origin). Poses are 4x4 matrices ``X_AB``; lengths in metres, angles in radians.

Joint coordinates: ``q`` holds one value per movable joint, in ``joint_names`` order (pinocchio's
order, the order of ``JointState.q_rad``): radians for revolute and continuous joints, metres for
prismatic ones. A continuous joint's angle is unbounded (limits +-inf).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from graspstate.common.resources import package_path

F64 = NDArray[np.float64]
# Written by graspstate.common.models.make_hand (not imported: it pulls in trimesh and scipy).
DEFAULT_HAND_URDF: Path = package_path("graspstate.common.models", "hand", "graspstate_hand.urdf")
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Facets around a sphere, cylinder or capsule primitive turned into a hull. The hull's vertices
# lie on the surface, so it is inscribed: at most r (1 - cos(pi / 16)) ~ 2 % of r inside.
_PRIMITIVE_STEPS = 16


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """The collision geometry of one link, in its frame F.

    - ``frame_id``: pinocchio frame id of the link (a BODY frame).
    - ``shapes``: one coal convex hull per URDF collision element, each in its own frame S.
    - ``X_FS`` (k, 4, 4): placement of each shape in F.
    - ``vertices_F``: hull vertices of each shape, (n_i, 3) m, expressed in F.
    - ``center_F`` (3,) m and ``radius_m``: a sphere in F holding every shape (broad phase).
    """

    name: str
    frame_id: int
    shapes: tuple[coal.ConvexBase, ...]
    X_FS: F64
    vertices_F: tuple[F64, ...]
    center_F: F64
    radius_m: float


@dataclass(eq=False)
class HandWorkspace:
    """Per-caller scratch: pinocchio ``Data`` and the configuration it was last computed at.

    ``q`` (nq,) and ``X_PF`` (L, 4, 4) are those of the last :meth:`HandModel.link_poses` call;
    ``point_jacobian`` reads them. Not thread-safe: one workspace per thread.
    """

    data: pin.Data
    q: F64 | None = None
    X_PF: F64 | None = field(default=None, repr=False)


def _read_only(a: ArrayLike) -> F64:
    out = np.array(a, dtype=float)
    out.flags.writeable = False
    return out


def _points_of(geom: coal.CollisionGeometry) -> np.ndarray:
    """Points (N, 3), in the shape frame S, whose convex hull is ``geom`` (round primitives: an
    inscribed polyhedron, see ``_PRIMITIVE_STEPS``)."""
    if isinstance(geom, coal.BVHModelBase):
        return np.asarray(geom.vertices(), dtype=float)
    if isinstance(geom, coal.ConvexBase):
        return np.asarray(geom.points(), dtype=float)
    if isinstance(geom, coal.Box):
        h = np.asarray(geom.halfSide, dtype=float)
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    n = _PRIMITIVE_STEPS
    ph = 2.0 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(ph), np.sin(ph), np.zeros(n)], axis=1)
    if isinstance(geom, coal.Cylinder):
        r, h = geom.radius, geom.halfLength
        return np.concatenate([ring * r + [0, 0, -h], ring * r + [0, 0, h]])
    th = np.pi * np.arange(1, n // 2) / (n // 2)
    sphere = np.concatenate([[[0, 0, 1], [0, 0, -1]]] + [
        ring * np.sin(t) + [0, 0, np.cos(t)] for t in th])
    if isinstance(geom, coal.Sphere):
        return sphere * geom.radius
    if isinstance(geom, coal.Capsule):
        r, h = geom.radius, geom.halfLength
        return np.concatenate([sphere * r + [0, 0, s * h] for s in (-1, 1)])
    raise ValueError(f"collision geometry {type(geom).__name__} is not supported")


def _convex_hull(points: np.ndarray) -> coal.ConvexBase:
    vec = coal.StdVec_Vec3s()  # convexHull wants coal's vector type, not a numpy array
    for p in points:
        vec.append(np.asarray(p, dtype=float))
    return coal.Convex.convexHull(vec, False, None)


def _link_geometries(model: pin.Model, geom_model: pin.GeometryModel) -> tuple[LinkGeometry, ...]:
    """Group the collision objects by link, in pinocchio frame order (the URDF tree order)."""
    by_frame: dict[int, list[tuple[coal.ConvexBase, F64]]] = {}
    for go in geom_model.geometryObjects:
        # pinocchio places geometry in the parent *joint* frame J: X_FS = X_JF^-1 X_JS.
        X_JF = model.frames[go.parentFrame].placement
        X_FS = (X_JF.inverse() * go.placement).homogeneous
        by_frame.setdefault(go.parentFrame, []).append((_convex_hull(_points_of(go.geometry)),
                                                        X_FS))
    links = []
    for fid in sorted(by_frame):
        shapes = tuple(s for s, _ in by_frame[fid])
        X_FS = np.stack([X for _, X in by_frame[fid]])
        verts = tuple(_read_only(np.asarray(s.points()) @ X[:3, :3].T + X[:3, 3])
                      for s, X in zip(shapes, X_FS, strict=True))
        allv = np.concatenate(verts)
        center = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
        radius = float(np.max(np.linalg.norm(allv - center, axis=1)))
        X_FS.flags.writeable = False
        links.append(LinkGeometry(model.frames[fid].name, fid, shapes, X_FS, verts,
                                  _read_only(center), radius))
    return tuple(links)


class HandModel:
    """A hand (or any fixed-base robot) from a URDF: immutable after :meth:`from_urdf`.

    Attributes: ``urdf_path``, ``name``, ``joint_names`` (movable joints in q order), ``nq``,
    ``q_lower`` / ``q_upper`` (nq,) rad or m, ``effort_limit`` (nq,) N m or N, and ``links`` (every
    link with collision geometry, in pinocchio's frame order: a depth-first walk of the tree from
    the root link). Setting an attribute raises ``AttributeError``; arrays are read-only.
    """

    def __init__(self, urdf_path: Path, model: pin.Model, links: tuple[LinkGeometry, ...]) -> None:
        self.urdf_path = urdf_path
        self.name: str = model.name
        self._model = model
        joints = list(model.joints)[1:]
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.nq: int = model.nv
        if any(j.nv != 1 for j in joints):
            raise ValueError(f"{urdf_path}: only 1-DoF joints (revolute, continuous, prismatic) "
                             "are supported")
        # Continuous joints are stored as (cos, sin) by pinocchio (nq 2, nv 1).
        self._idx_q = np.array([j.idx_q for j in joints])
        self._cont = [(j.idx_q, j.idx_v) for j in joints if j.nq == 2]
        lo = model.lowerPositionLimit[self._idx_q].copy()
        hi = model.upperPositionLimit[self._idx_q].copy()
        for _, iv in self._cont:
            lo[iv], hi[iv] = -np.inf, np.inf
        self.q_lower = _read_only(lo)
        self.q_upper = _read_only(hi)
        self.effort_limit = _read_only(model.effortLimit)
        self.links = links
        self._frame_list = [lk.frame_id for lk in links]
        # (L, 1, nq) 1.0 where joint j moves link l (pinocchio's supports of its parent joint),
        # for the batched point Jacobians from the world-frame joint Jacobians.
        moves = np.zeros((len(links), 1, self.nq))
        for i, lk in enumerate(links):
            for j in model.supports[model.frames[lk.frame_id].parentJoint][1:]:
                moves[i, 0, model.joints[j].idx_v] = 1.0
        moves.flags.writeable = False
        self._moves = moves
        self._frozen = True

    def __setattr__(self, name: str, value: object) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"HandModel is immutable (tried to set {name!r})")
        super().__setattr__(name, value)

    @classmethod
    def from_urdf(cls, path: Path | str, package_dirs: tuple[Path, ...] = ()) -> HandModel:
        """Load the URDF at ``path``; mesh paths resolve against its folder (and
        ``package_dirs`` for ``package://`` URIs). The root link is taken as the palm frame P."""
        path = Path(path).resolve()
        model = pin.buildModelFromUrdf(str(path))
        dirs = [str(path.parent), *(str(Path(d).resolve()) for d in package_dirs)]
        geom_model = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                           package_dirs=dirs)
        return cls(path, model, _link_geometries(model, geom_model))

    @property
    def pin_model(self) -> pin.Model:
        """The pinocchio model (treat as const: the hand must not change after loading)."""
        return self._model

    def link_index(self, name: str) -> int:
        """Index into ``links`` of the link called ``name``."""
        for i, lk in enumerate(self.links):
            if lk.name == name:
                return i
        raise KeyError(f"{self.name}: no link {name!r} with collision geometry")

    def new_workspace(self) -> HandWorkspace:
        """A fresh workspace for one caller."""
        return HandWorkspace(self._model.createData())

    def pin_configuration(self, q: ArrayLike) -> F64:
        """pinocchio's configuration vector (model.nq) from ``q`` (nq,)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise ValueError(f"{self.name}: q has shape {q.shape}, expected ({self.nq},)")
        if not self._cont:
            return q
        qp = np.empty(self._model.nq)
        qp[self._idx_q] = q
        for iq, iv in self._cont:
            qp[iq], qp[iq + 1] = np.cos(q[iv]), np.sin(q[iv])
        return qp

    def link_poses(self, q: ArrayLike, ws: HandWorkspace) -> F64:
        """``X_PF`` (L, 4, 4) of every entry of ``links`` at ``q`` (nq,).

        Runs forward kinematics and the joint Jacobians into ``ws`` so that
        :meth:`point_jacobian` at this configuration only reads them.
        """
        qp = self.pin_configuration(q)
        model, data = self._model, ws.data
        pin.computeJointJacobians(model, data, qp)  # also does the forward kinematics
        pin.updateFramePlacements(model, data)
        # One bulk copy of the frame placements: per-element access from Python costs ~0.5 us each.
        oMf = data.oMf.tolist()
        X = np.array([oMf[f].homogeneous for f in self._frame_list]).reshape(-1, 4, 4)
        ws.q = np.array(q, dtype=float)
        ws.X_PF = X
        return X

    def point_jacobian(self, ws: HandWorkspace, link_index: int, p_P: ArrayLike) -> F64:
        """``d p_P / d q`` (3, nq) of a point fixed on link ``links[link_index]`` that is at
        ``p_P`` (3, m, in P) at the workspace's configuration (the last :meth:`link_poses`).

        v_p = v_F + w x (p - o_F), with the frame's twist in P (pinocchio LOCAL_WORLD_ALIGNED).
        """
        if ws.X_PF is None:
            raise RuntimeError("point_jacobian before link_poses on this workspace")
        # eigenpy returns a 6-vector for a one-joint model: keep the documented (6, nq) shape.
        J = pin.getFrameJacobian(self._model, ws.data, self._frame_list[link_index],
                                 _LWA).reshape(6, self.nq)
        rx, ry, rz = (np.asarray(p_P, dtype=float) - ws.X_PF[link_index, :3, 3]).tolist()
        # J_v - [r]x J_w: a 3x3 product is faster from Python than row-by-row arithmetic.
        S = np.array([[0.0, -rz, ry], [rz, 0.0, -rx], [-ry, rx, 0.0]])
        return J[:3] - S @ J[3:]

    def point_jacobians(self, ws: HandWorkspace, link_indices: ArrayLike, p_P: ArrayLike) -> F64:
        """:meth:`point_jacobian` of n points at once: (n, 3, nq) for points ``p_P`` (n, 3) m in
        P, point i fixed on link ``links[link_indices[i]]``, at the workspace's configuration.

        One read of pinocchio's world-frame joint Jacobians (``data.J``, the motion subspaces as
        twists at the origin of P) instead of one frame Jacobian per point, zero for the joints
        that do not move the link. Bit for bit :meth:`point_jacobian`'s result: the same shift
        to the frame origin as pinocchio's ``LOCAL_WORLD_ALIGNED`` (``v - o_F x w``), then the
        same ``J_v - [r]x J_w`` product (an estimator replay at 1 kHz amplifies a last-bit
        difference to ~0.05 mm).
        """
        if ws.X_PF is None:
            raise RuntimeError("point_jacobians before link_poses on this workspace")
        idx = np.asarray(link_indices, dtype=np.int64).reshape(-1)
        p = np.asarray(p_P, dtype=float).reshape(-1, 3)
        if idx.shape[0] != p.shape[0]:
            raise ValueError(f"{idx.shape[0]} link indices for {p.shape[0]} points")
        Jm = ws.data.J.reshape(6, self.nq) * self._moves[idx]  # (n, 6, nq), world frame
        o = ws.X_PF[idx, :3, 3]  # (n, 3) link frame origins
        v, w = Jm[:, :3], Jm[:, 3:]  # views: v becomes the frame's LOCAL_WORLD_ALIGNED rows
        ox, oy, oz = o[:, 0, None], o[:, 1, None], o[:, 2, None]
        v[:, 0] -= oy * w[:, 2] - oz * w[:, 1]
        v[:, 1] -= oz * w[:, 0] - ox * w[:, 2]
        v[:, 2] -= ox * w[:, 1] - oy * w[:, 0]
        r = p - o
        S = np.zeros((idx.shape[0], 3, 3))  # [r]x per point
        S[:, 0, 1], S[:, 0, 2] = -r[:, 2], r[:, 1]
        S[:, 1, 0], S[:, 1, 2] = r[:, 2], -r[:, 0]
        S[:, 2, 0], S[:, 2, 1] = -r[:, 1], r[:, 0]
        return v - S @ w
