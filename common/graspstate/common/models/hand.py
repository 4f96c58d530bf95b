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

What a URDF must be for the estimator (:func:`check_urdf`, run by :meth:`HandModel.from_urdf`;
each error names the joint or link, as :class:`UrdfError`):

- joints: ``revolute`` and ``prismatic`` with ``<limit lower upper effort velocity>`` (finite,
  lower < upper; every ``<limit>`` needs ``effort`` and ``velocity``, as URDF says; the
  simulator needs ``effort`` > 0), ``continuous`` or ``fixed``; no ``floating`` or ``planar``
  joint (one value per joint) and no ``<mimic>`` (a coupled joint is not an independent
  coordinate, which the EKF's bias per joint assumes);
- collision geometry: at least one link has some (contacts are found between collision shapes);
  ``box``, ``cylinder``, ``sphere`` or ``mesh`` (a mesh file must exist). A link without
  collision geometry is allowed (a palm mount, a knuckle between two joints, a tool frame), but
  a movable joint whose child and descendants all lack it can never be seen in a contact: that
  is logged as a warning naming the joint (its bias stays at its prior).

Hands: the project hand (:data:`DEFAULT_HAND_URDF`) and any hand shipped as data under
``graspstate/common/models/hands/<name>/<name>.urdf`` (:data:`SHIPPED_HANDS_DIR`) are named in
recordings by their file name (:func:`hand_model_id`) and found again by
:func:`resolve_hand_urdf`; any other URDF by its path.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from graspstate.common.log import get_logger
from graspstate.common.resources import package_path

F64 = NDArray[np.float64]
_LOG = get_logger("models.hand")
# Written by graspstate.common.models.make_hand (not imported: it pulls in trimesh and scipy).
DEFAULT_HAND_URDF: Path = package_path("graspstate.common.models", "hand", "graspstate_hand.urdf")
# Further hands shipped as data: <name>/<name>.urdf with their meshes beside them.
SHIPPED_HANDS_DIR: Path = package_path("graspstate.common.models", "hands")
_SUPPORTED_JOINTS = ("revolute", "continuous", "prismatic", "fixed")
_SUPPORTED_GEOMETRY = ("box", "cylinder", "sphere", "mesh")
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
        try:
            hull = _convex_hull(_points_of(go.geometry))
        except ValueError as exc:
            raise UrdfError(f"link {model.frames[go.parentFrame].name!r}: {exc}") from exc
        by_frame.setdefault(go.parentFrame, []).append((hull, X_FS))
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


class UrdfError(ValueError):
    """A URDF the estimator cannot use; the message names the file and the joint or link."""


def package_search_dirs(urdf_dir: Path, package_dirs: Sequence[Path | str] = ()) -> list[Path]:
    """Where ``package://NAME/...`` URIs are looked up (``<dir>/NAME/...``), in order: the
    given ``package_dirs``, then the URDF's folder and the two above it (a ROS package's
    ``NAME/urdf/x.urdf`` beside ``NAME/meshes/``), then ``$ROS_PACKAGE_PATH``."""
    ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    out: list[Path] = []
    for d in (*map(Path, package_dirs), urdf_dir, urdf_dir.parent, urdf_dir.parent.parent, *ros):
        d = d.resolve()
        if d not in out:
            out.append(d)
    return out


def _mesh_path(filename: str, urdf_dir: Path, package_dirs: Sequence[Path | str]) -> Path | None:
    """Where a ``<mesh filename>`` lies (None: a ``package://`` URI found in no folder of
    :func:`package_search_dirs`)."""
    url = urlparse(filename)
    if url.scheme == "package":
        rel = Path(url.netloc) / url.path.lstrip("/")
        for d in package_search_dirs(urdf_dir, package_dirs):
            if (d / rel).is_file():
                return d / rel
        return None
    if url.scheme == "file":
        return Path(url.path)
    path = Path(filename)
    return path if path.is_absolute() else urdf_dir / path


def check_urdf(path: Path | str, package_dirs: tuple[Path, ...] = ()) -> list[str]:
    """Check that the URDF at ``path`` is one the estimator can use (rules in the module text).

    Raises :class:`UrdfError` naming the file and the first joint or link at fault; returns the
    warnings (movable joints that move no collision geometry), also logged.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise UrdfError(f"{path}: cannot read the URDF: {exc}") from exc
    if root.tag != "robot":
        raise UrdfError(f"{path}: the root element is <{root.tag}>, expected <robot>")
    links = {lk.get("name", ""): lk for lk in root.findall("link")}
    with_collision: set[str] = set()
    for name, lk in links.items():
        for k, col in enumerate(lk.findall("collision")):
            geom = col.find("geometry")
            kinds = [] if geom is None else [g.tag for g in geom]
            if len(kinds) != 1:
                raise UrdfError(f"{path}: link {name!r}: collision element {k} has "
                                f"{len(kinds)} geometries, expected one")
            if kinds[0] not in _SUPPORTED_GEOMETRY:
                raise UrdfError(f"{path}: link {name!r}: collision geometry <{kinds[0]}> is not "
                                f"supported (use one of {', '.join(_SUPPORTED_GEOMETRY)})")
            if kinds[0] == "mesh":
                assert geom is not None
                mesh = geom[0].get("filename", "")
                found = _mesh_path(mesh, path.parent, package_dirs)
                if found is None:
                    dirs = ", ".join(str(d) for d in package_search_dirs(path.parent,
                                                                         package_dirs))
                    raise UrdfError(f"{path}: link {name!r}: collision mesh {mesh!r} not found "
                                    f"(package folders searched: {dirs})")
                if not found.is_file():
                    raise UrdfError(f"{path}: link {name!r}: collision mesh {mesh!r} not found "
                                    f"(looked at {found})")
            with_collision.add(name)
    children: dict[str, list[tuple[str, str]]] = {}  # parent link -> (joint, child link)
    movable: list[tuple[str, str]] = []  # (joint, child link)
    for j in root.findall("joint"):
        name, kind = j.get("name", ""), j.get("type", "")
        if kind not in _SUPPORTED_JOINTS:
            raise UrdfError(f"{path}: joint {name!r} is {kind or 'untyped'}: only "
                            f"{', '.join(_SUPPORTED_JOINTS)} joints are supported (one "
                            "coordinate per joint)")
        mimic = j.find("mimic")
        if mimic is not None:
            raise UrdfError(f"{path}: joint {name!r} mimics joint {mimic.get('joint')!r}: mimic "
                            "(coupled) joints are not supported; make it an independent joint")
        parent, child = j.find("parent"), j.find("child")
        p_name = "" if parent is None else parent.get("link", "")
        c_name = "" if child is None else child.get("link", "")
        for role, link in (("parent", p_name), ("child", c_name)):
            if link not in links:
                raise UrdfError(f"{path}: joint {name!r}: {role} link {link!r} is not in the URDF")
        limit = j.find("limit")
        if limit is not None:
            for attr in ("effort", "velocity"):  # urdfdom (pinocchio's parser) needs both
                if limit.get(attr) is None:
                    raise UrdfError(f"{path}: joint {name!r}: <limit> has no {attr}=... (URDF "
                                    f"requires it; effort in N m or N, velocity in rad/s or "
                                    "m/s)")
        if kind in ("revolute", "prismatic"):
            lo = None if limit is None else limit.get("lower")
            hi = None if limit is None else limit.get("upper")
            if lo is None or hi is None:
                raise UrdfError(f"{path}: joint {name!r} ({kind}) has no <limit lower=... "
                                "upper=...>: the estimator needs the joint's range")
            try:
                lo_v, hi_v = float(lo), float(hi)
            except ValueError:
                raise UrdfError(f"{path}: joint {name!r}: limits {lo!r}, {hi!r} are not "
                                "numbers") from None
            if not (np.isfinite(lo_v) and np.isfinite(hi_v) and lo_v < hi_v):
                raise UrdfError(f"{path}: joint {name!r}: limits lower {lo_v:g} upper "
                                f"{hi_v:g}: expected finite values with lower < upper")
        children.setdefault(p_name, []).append((name, c_name))
        if kind != "fixed":
            movable.append((name, c_name))
    if not with_collision:
        raise UrdfError(f"{path}: no link has collision geometry (links: {', '.join(links)}): "
                        "the estimator finds contacts between collision shapes")

    def sees_collision(link: str) -> bool:
        return link in with_collision or any(sees_collision(c) for _, c in
                                             children.get(link, []))

    warnings = [f"{path.name}: joint {j!r} moves no link with collision geometry (its child "
                f"{c!r} and what hangs below it have none): no contact can ever involve it"
                for j, c in movable if not sees_collision(c)]
    for w in warnings:
        _LOG.warning("%s", w)
    return warnings


def _is_below(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
    except ValueError:
        return False
    return True


def hand_model_id(urdf: Path | str) -> str:
    """How a recording (``SceneInit.hand_model``) names the hand of ``urdf``: a shipped hand by
    its file name (``graspstate_hand.urdf``, ``<name>.urdf`` of :data:`SHIPPED_HANDS_DIR`), found
    in the installed package by whoever reads it; any other URDF by its absolute path."""
    path = Path(urdf).resolve()
    if path == DEFAULT_HAND_URDF.resolve():
        return DEFAULT_HAND_URDF.name
    if _is_below(path, SHIPPED_HANDS_DIR) and shipped_hand_urdf(path.name) == path:
        return path.name
    return str(path)


def shipped_hand_urdf(name: str) -> Path | None:
    """The shipped hand called ``name`` (its URDF file name or stem: ``graspstate_hand``,
    ``tripod3.urdf``), or None."""
    stem = name[:-5] if name.endswith(".urdf") else name
    if not stem or "/" in stem or "\\" in stem:
        return None
    if stem == DEFAULT_HAND_URDF.stem:
        return DEFAULT_HAND_URDF
    path = SHIPPED_HANDS_DIR / stem / f"{stem}.urdf"
    return path.resolve() if path.is_file() else None


def shipped_hand_names() -> tuple[str, ...]:
    """Stems of every shipped hand (the project hand first)."""
    extra = sorted(p.name for p in SHIPPED_HANDS_DIR.iterdir()
                   if (p / f"{p.name}.urdf").is_file()) if SHIPPED_HANDS_DIR.is_dir() else []
    return (DEFAULT_HAND_URDF.stem, *extra)


def resolve_hand_urdf(name_or_path: Path | str, *, files_first: bool = False) -> Path:
    """The URDF that ``name_or_path`` means.

    As a recording names it (``SceneInit.hand_model``, the default): a bare file name or stem
    of a shipped hand (:func:`shipped_hand_urdf`) is that hand, wherever the package is
    installed; else an existing file (absolute, or relative to the working directory); else a
    shipped hand by the path's file name (recordings of another install name the project hand
    with a folder). With ``files_first`` (a command's ``--hand`` argument), an existing file
    comes first, so a user's ``./tripod3.urdf`` is not the shipped hand of that name.
    ``FileNotFoundError`` naming the shipped hands when neither applies."""
    path = Path(name_or_path)
    shipped = shipped_hand_urdf(path.name)
    if files_first and path.is_file():
        return path.resolve()
    if shipped is not None and len(path.parts) == 1:  # a bare name: the shipped hand first
        return shipped
    if path.is_file():
        return path.resolve()
    if shipped is not None:
        return shipped
    raise FileNotFoundError(f"hand {str(name_or_path)!r} is neither a URDF file nor a shipped "
                            f"hand ({', '.join(shipped_hand_names())})")


class HandModel:
    """A hand (or any fixed-base robot) from a URDF: immutable after :meth:`from_urdf`.

    Attributes: ``urdf_path``, ``name``, ``joint_names`` (movable joints in q order), ``nq``,
    ``q_lower`` / ``q_upper`` (nq,) rad or m, ``effort_limit`` (nq,) N m or N, ``links`` (every
    link with collision geometry, in pinocchio's frame order: a depth-first walk of the tree from
    the root link), ``package_dirs`` (where ``package://`` URIs are looked up), ``root_link``
    (the name of the URDF's root link, frame P) and ``leaf_links`` (the names of the entries of
    ``links`` with no other entry further out on their branch: the fingertips). Setting an
    attribute raises ``AttributeError``; arrays are read-only.
    """

    def __init__(self, urdf_path: Path, model: pin.Model, links: tuple[LinkGeometry, ...],
                 package_dirs: tuple[Path, ...] = ()) -> None:
        self.urdf_path = urdf_path
        self.package_dirs: tuple[Path, ...] = tuple(package_dirs)
        self.name: str = model.name
        self._model = model
        joints = list(model.joints)[1:]
        self.joint_names: tuple[str, ...] = tuple(model.names[1:])
        self.nq: int = model.nv
        for name, j in zip(self.joint_names, joints, strict=True):
            if j.nv != 1:
                raise UrdfError(f"{urdf_path}: joint {name!r} has {j.nv} degrees of freedom: "
                                "only 1-DoF joints (revolute, continuous, prismatic) are "
                                "supported")
        if not links:
            raise UrdfError(f"{urdf_path}: no link has collision geometry")
        # The root link (frame P): the first BODY frame, attached to the universe.
        self.root_link: str = next(f.name for f in model.frames
                                   if f.type == pin.FrameType.BODY and f.parentJoint == 0)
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
        # Leaves: links no other link of ``links`` lies further out from (fingertips).
        parent_joint = [model.frames[lk.frame_id].parentJoint for lk in links]
        self.leaf_links: tuple[str, ...] = tuple(
            lk.name for lk, jl in zip(links, parent_joint, strict=True)
            if not any(jm != jl and jl in model.supports[jm] for jm in parent_joint))
        self._frozen = True

    def __setattr__(self, name: str, value: object) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"HandModel is immutable (tried to set {name!r})")
        super().__setattr__(name, value)

    @classmethod
    def from_urdf(cls, path: Path | str, package_dirs: tuple[Path, ...] = ()) -> HandModel:
        """Load the URDF at ``path``; mesh paths resolve against its folder, ``package://``
        URIs as :func:`package_search_dirs` says (``package_dirs`` first). The root link is
        taken as the palm frame P.

        Raises :class:`UrdfError` naming the joint or link for a URDF the estimator cannot use
        (:func:`check_urdf`)."""
        path = Path(path).resolve()
        check_urdf(path, package_dirs)
        dirs = [str(d) for d in package_search_dirs(path.parent, package_dirs)]
        try:
            model = pin.buildModelFromUrdf(str(path))
            geom_model = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                               package_dirs=dirs)
        except (ValueError, RuntimeError) as exc:  # urdfdom's details go to stderr
            raise UrdfError(f"{path}: pinocchio cannot read it: {exc}") from exc
        return cls(path, model, _link_geometries(model, geom_model),
                   tuple(Path(d).resolve() for d in package_dirs))

    def mesh_file(self, filename: str) -> Path | None:
        """Where the URDF's ``<mesh filename>`` lies (relative to the URDF's folder, or a
        ``package://`` URI looked up there and in ``package_dirs``); None if in no folder."""
        return _mesh_path(filename, self.urdf_path.parent, self.package_dirs)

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
