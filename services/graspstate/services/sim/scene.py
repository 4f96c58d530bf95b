"""The MuJoCo scene of one experiment: hand (from its URDF), arm, object, table, camera, lights.

Built with ``mujoco.MjSpec`` from the same URDF the estimator reads; nothing here knows the hand's
link or joint names.

- Arm: the palm (the URDF root link, frame P) gets a free joint and is welded (a stiff equality
  constraint) to a *mocap* body ``arm`` whose pose the scripted arm sets every step: the palm stays
  where the scenario puts it (fixed until the object is held, then lifting it) up to sub-millimetre
  deflections under load. A mocap palm alone would not do: MuJoCo's friction acts on velocities,
  and a teleported mocap body has none, so it could not drag a held object along.
- Fingers: one position actuator per joint, its force limited to the URDF effort limit (times the
  scenario's torque scale), with joint damping and armature that keep the light links stable at a
  1 ms step. Gravity is compensated on every hand body (as a real hand controller does), so the
  actuator torques are what the contacts and the finger motion need.
- Object: a free body; its coacd convex pieces are the collision geoms (group 3, hidden), its
  render parts are visual-only geoms (group 1; the water bottle's body is transparent), its
  AprilTags textured squares (see :mod:`graspstate.services.sim.tags`). Mass from the model, spread
  uniformly over the pieces.
- Contacts: hand-object, hand-table and object-table only (no finger-finger contacts); elliptic
  friction cones, torsional friction (condim 4), stiff-ish soft contacts.
- Camera: fixed in the world where a robot head would be, looking at the grasp.

World frame W: z up, the table top at z = 0.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames
from graspstate.common.log import get_logger
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel, shipped_hand_urdf
from graspstate.common.models.objects import ObjectModel, TagDefinition
from graspstate.services.sim import realism as rl
from graspstate.services.sim.tags import add_tag

F64 = NDArray[np.float64]
_LOG = get_logger("sim.scene")

TIMESTEP_S = 0.001
FINGER_FRICTION = (1.0, 0.01, 0.0001)  # sliding, torsional (m), rolling (m)
TABLE_FRICTION = (0.4, 0.005, 0.0001)
CONTACT_SOLREF = (0.008, 1.0)  # time constant (s), damping ratio
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
JOINT_DAMPING = 0.15  # N m s / rad
JOINT_ARMATURE = 0.002  # kg m^2, reflected motor inertia
ACTUATOR_KP = 20.0  # N m / rad
ARM_SOLREF = (0.004, 1.0)  # stiff weld of the palm to the arm
TABLE_HALF_M = (0.35, 0.45, 0.02)
# Collision bits: hand (1) meets object and table (2); object and table meet everything.
_HAND_BITS = (1, 0)  # contype, conaffinity
_WORLD_BITS = (2, 3)
GROUP_VISUAL = 1
GROUP_TAG = 2
GROUP_COLLISION = 3
HAND_RGBA = (0.78, 0.80, 0.84, 1.0)


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera at ``pos_W`` looking at ``target_W`` (m), ``fovy_deg`` vertical."""

    pos_W: tuple[float, float, float]
    target_W: tuple[float, float, float]
    fovy_deg: float = 45.0
    width: int = 640
    height: int = 480


@dataclass(frozen=True)
class SceneSpec:
    """Everything that makes one scene; poses are 4x4 in W, joint angles in HandModel order."""

    object_name: str
    X_WP: F64  # palm at the start
    X_WO: F64  # object at the start
    posture_init: Mapping[str, float]  # hand joints at the start, by name (rad; others 0)
    camera: CameraSpec
    torque_scale: float = 1.0  # actuator force limit = URDF effort limit * this
    supports: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    hand_urdf: Path = DEFAULT_HAND_URDF
    object_friction: float | None = None  # None: the object model's


@dataclass
class Scene:
    """The compiled model and the indices the simulation needs (all in HandModel joint order)."""

    model: mujoco.MjModel
    spec: SceneSpec
    hand: HandModel
    obj: ObjectModel
    qpos_adr: NDArray[np.int64]  # (nq,)
    dof_adr: NDArray[np.int64]  # (nq,)
    actuator_ids: NDArray[np.int64]  # (nq,)
    palm_body: int
    palm_qpos_adr: int  # of the palm's free joint
    arm_mocap: int
    object_body: int
    object_qpos_adr: int
    camera_id: int
    K: F64  # (3, 3) intrinsics of the camera, px
    q_init: F64  # (nq,) joints at the start
    realism: rl.RealismDraw  # how the simulated hand, object and sensors differ from the models
    tag_X_OT: tuple[F64, ...]  # where the simulated object carries its tags (model order, in O)
    hand_body_link: dict[int, str] = field(default_factory=dict)  # MuJoCo body id -> link name

    # ----- state access -------------------------------------------------------------------
    def palm_pose(self, data: mujoco.MjData) -> F64:
        """``X_WP`` (4x4) of the palm now."""
        return frames.pose(data.xmat[self.palm_body].reshape(3, 3), data.xpos[self.palm_body])

    def object_pose(self, data: mujoco.MjData) -> F64:
        """``X_WO`` (4x4) of the object now."""
        return frames.pose(data.xmat[self.object_body].reshape(3, 3),
                           data.xpos[self.object_body])

    def camera_pose(self, data: mujoco.MjData) -> F64:
        """``X_WC`` (4x4) of the camera with OpenCV axes (z forward, x right, y down)."""
        # MuJoCo cameras look along -z with y up: flip y and z.
        R = data.cam_xmat[self.camera_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        return frames.pose(R, data.cam_xpos[self.camera_id])

    def joint_positions(self, data: mujoco.MjData) -> F64:
        """True joint angles (nq,) rad."""
        return data.qpos[self.qpos_adr].copy()

    def joint_torques(self, data: mujoco.MjData) -> F64:
        """Actuator torque on each joint (nq,) N m (``qfrc_actuator``)."""
        return data.qfrc_actuator[self.dof_adr].copy()

    def contact_links(self, data: mujoco.MjData) -> list[str]:
        """Names of the hand links touching the object now (sorted, unique)."""
        links = set()
        gb = self.model.geom_bodyid
        for c in data.contact[: data.ncon]:
            b1, b2 = int(gb[c.geom1]), int(gb[c.geom2])
            if b1 == self.object_body and b2 in self.hand_body_link:
                links.add(self.hand_body_link[b2])
            elif b2 == self.object_body and b1 in self.hand_body_link:
                links.add(self.hand_body_link[b1])
        return sorted(links)

    def set_palm(self, data: mujoco.MjData, X_WP: F64) -> None:
        """Move the arm: the palm goes to ``X_WP`` (4x4)."""
        data.mocap_pos[self.arm_mocap] = X_WP[:3, 3]
        data.mocap_quat[self.arm_mocap] = frames.quat_wxyz_from_matrix(X_WP[:3, :3])

    def set_targets(self, data: mujoco.MjData, q_target: F64) -> None:
        """Joint position targets (nq,) rad, clipped to the joint limits."""
        data.ctrl[self.actuator_ids] = np.clip(q_target, self.hand.q_lower, self.hand.q_upper)

    def reset(self, data: mujoco.MjData) -> None:
        """Put the scene in its start state (palm, joints, object) and run forward kinematics."""
        mujoco.mj_resetData(self.model, data)
        self.set_palm(data, self.spec.X_WP)
        data.qpos[self.qpos_adr] = self.q_init
        for adr, X in ((self.palm_qpos_adr, self.spec.X_WP),
                       (self.object_qpos_adr, self.spec.X_WO)):
            data.qpos[adr:adr + 3] = X[:3, 3]
            data.qpos[adr + 3:adr + 7] = frames.quat_wxyz_from_matrix(X[:3, :3])
        self.set_targets(data, self.q_init)
        mujoco.mj_forward(self.model, data)


def look_at(pos: F64, target: F64) -> F64:
    """Rotation (3x3) of a MuJoCo camera at ``pos`` looking at ``target`` (-z forward, y up,
    the image's up towards the world's +z)."""
    up = np.array([0.0, 0.0, 1.0])
    back = np.asarray(pos, float) - np.asarray(target, float)
    z = back / np.linalg.norm(back)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def intrinsics(width: int, height: int, fovy_deg: float) -> F64:
    """``K`` of MuJoCo's pinhole render; pixel centres at integer coordinates (OpenCV)."""
    f = 0.5 * height / np.tan(0.5 * np.radians(fovy_deg))
    return np.array([[f, 0.0, 0.5 * width - 0.5], [0.0, f, 0.5 * height - 0.5], [0.0, 0.0, 1.0]])


def _quat(R: F64) -> list[float]:
    return frames.quat_wxyz_from_matrix(R).tolist()


def _add_hand(spec: mujoco.MjSpec, hand: HandModel, torque_scale: float) -> None:
    """Tune the URDF's bodies, joints and geoms in place and add one actuator per joint."""
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:  # URDF collision elements
            geom.contype, geom.conaffinity = _HAND_BITS
            geom.group = GROUP_COLLISION
            geom.friction = FINGER_FRICTION
            geom.condim = 4
            geom.solref = CONTACT_SOLREF
            geom.solimp = CONTACT_SOLIMP
        else:
            geom.group = GROUP_VISUAL
            geom.rgba = HAND_RGBA
    for i, name in enumerate(hand.joint_names):
        joint = spec.joint(name)
        if joint is None:
            raise ValueError(f"{hand.urdf_path}: MuJoCo's URDF import has no joint {name!r}")
        if not (np.isfinite(hand.effort_limit[i]) and hand.effort_limit[i] > 0.0):
            raise ValueError(f"{hand.urdf_path}: joint {name!r} has effort limit "
                             f"{hand.effort_limit[i]:g}: the simulator's actuator needs a "
                             "positive <limit effort=...>")
        joint.damping = [JOINT_DAMPING, 0.0, 0.0]  # MuJoCo 4: (linear, 2 higher-order terms)
        joint.armature = JOINT_ARMATURE
        limit = float(hand.effort_limit[i]) * torque_scale
        act = spec.add_actuator(name=f"{name}_pos", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=ACTUATOR_KP)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [float(hand.q_lower[i]), float(hand.q_upper[i])]


def _perturb_links(spec: mujoco.MjSpec, hand: HandModel, errors_m: F64) -> None:
    """Lengthen each joint's offset from its parent link by ``errors_m`` (nq,) m: the body a
    joint moves sits that much further along its URDF origin (link-length tolerance)."""
    for name, err in zip(hand.joint_names, errors_m, strict=True):
        body = spec.joint(name).parent
        pos = np.asarray(body.pos, float)
        norm = float(np.linalg.norm(pos))
        if err and norm > 1e-9:
            body.pos = (pos * (1.0 + err / norm)).tolist()


def _add_arm(spec: mujoco.MjSpec, palm: mujoco.MjsBody, X_WP: F64) -> None:
    """Free the palm and weld it to the mocap body ``arm`` at the same pose."""
    pos, quat = X_WP[:3, 3].tolist(), _quat(X_WP[:3, :3])
    palm.pos, palm.quat = pos, quat
    palm.add_freejoint(name="palm_free")
    spec.worldbody.add_body(name="arm", mocap=True, pos=pos, quat=quat)
    spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1="arm", name2=palm.name,
                      objtype=mujoco.mjtObj.mjOBJ_BODY, solref=list(ARM_SOLREF),
                      data=[0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0])


def _add_object(spec: mujoco.MjSpec, obj: ObjectModel, X_WO: F64, friction: float,
                realism: rl.RealismDraw) -> list[F64]:
    """The object as simulated: the model's pieces, parts and tags mapped by the run's shape
    mismatch (``realism.deform``, identity at realism ``none``), at the model's mass. Returns
    the simulated tags' poses ``X_OT`` (model order)."""
    body = spec.worldbody.add_body(name="object", pos=X_WO[:3, 3].tolist(),
                                   quat=_quat(X_WO[:3, :3]))
    body.add_freejoint(name="object_free")
    pieces = [realism.deform(np.asarray(p.vertices_O, float)) for p in obj.pieces]
    # The model's mass (a scaled object of the same material would be heavier: the estimator
    # does not use the mass, the squeeze does not care) spread over the scaled volume.
    volumes = [p.volume_m3 * float(np.prod(realism.object_scale)) for p in obj.pieces]
    density = obj.mass_kg / float(sum(volumes))
    for k, verts in enumerate(pieces):
        mesh = spec.add_mesh(name=f"object_piece_{k}")
        mesh.uservert = verts.ravel().tolist()
        body.add_geom(name=f"object_piece_{k}", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=mesh.name, density=density, group=GROUP_COLLISION,
                      contype=_WORLD_BITS[0], conaffinity=_WORLD_BITS[1],
                      friction=[friction, 0.005, 0.0001], condim=4, solref=CONTACT_SOLREF,
                      solimp=CONTACT_SOLIMP, rgba=[0.2, 0.8, 0.2, 0.5])
    for part in obj.parts:
        mesh = spec.add_mesh(name=f"object_{part.name}")
        mesh.uservert = realism.deform(np.asarray(part.vertices, float)).ravel().tolist()
        mesh.userface = np.asarray(part.faces, np.int64).ravel().tolist()
        rgba = list(part.rgba)
        body.add_geom(name=f"object_{part.name}", type=mujoco.mjtGeom.mjGEOM_MESH,
                      meshname=mesh.name, contype=0, conaffinity=0, group=GROUP_VISUAL,
                      density=0.0, rgba=rgba)
    tag_poses = [simulated_tag_pose(obj, tag, realism) for tag in obj.tags]
    for k, (tag, X_OT) in enumerate(zip(obj.tags, tag_poses, strict=True)):
        add_tag(spec, body, f"object_tag_{k}", tag.tag_id, tag.size_m, X_OT, group=GROUP_TAG)
    return tag_poses


def simulated_tag_pose(obj: ObjectModel, tag: TagDefinition, realism: rl.RealismDraw) -> F64:
    """Where the simulated object carries ``tag`` (``X_OT`` in O): the model's pose mapped by the
    shape mismatch, then lifted onto the simulated surface (no face may cover the sticker)."""
    X = realism.deform_pose(np.asarray(tag.X_OT))
    if realism.shape_amplitude_m == 0.0 and np.all(realism.object_scale == 1.0):
        return X
    tris = np.concatenate([realism.deform(np.asarray(p.vertices, float))[np.asarray(p.faces)]
                           for p in obj.parts if p.name != "tag_patch"])
    return rl.lift_onto_surface(X, 0.5 * tag.size_m, tris)


def _add_environment(spec: mujoco.MjSpec, scene: SceneSpec) -> None:
    spec.option.timestep = TIMESTEP_S
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.noslip_iterations = 4  # removes the slow creep of soft contacts under load
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.compiler.inertiagrouprange = [GROUP_COLLISION, GROUP_COLLISION]
    spec.visual.global_.offwidth = max(scene.camera.width, 1280)
    spec.visual.global_.offheight = max(scene.camera.height, 960)
    spec.visual.quality.shadowsize = 2048
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.78, 0.80, 0.84],
                     rgb2=[0.30, 0.32, 0.36], width=256, height=1536)
    world = spec.worldbody
    wood = spec.add_material(name="table_mat", rgba=[0.62, 0.55, 0.46, 1.0], specular=0.05)
    hx, hy, hz = TABLE_HALF_M
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, hz],
                   pos=[0.0, 0.0, -hz], material=wood.name, contype=_WORLD_BITS[0],
                   conaffinity=_WORLD_BITS[1], friction=TABLE_FRICTION, group=0,
                   solref=CONTACT_SOLREF)
    for k, (half, pos) in enumerate(scene.supports):
        world.add_geom(name=f"support_{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half),
                       pos=list(pos), rgba=[0.35, 0.37, 0.42, 1.0], contype=_WORLD_BITS[0],
                       conaffinity=_WORLD_BITS[1], friction=TABLE_FRICTION, group=0)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.1],
                   pos=[0.0, 0.0, -0.75], rgba=[0.3, 0.32, 0.35, 1.0], contype=0, conaffinity=0)
    world.add_light(name="key", pos=[-0.3, -0.2, 1.2], dir=[0.25, 0.15, -1.0],
                    diffuse=[0.55, 0.55, 0.55], castshadow=True)
    world.add_light(name="fill", pos=[0.6, 0.4, 0.9], dir=[-0.6, -0.4, -0.9],
                    diffuse=[0.25, 0.25, 0.25], castshadow=False)
    cam = scene.camera
    R = look_at(np.asarray(cam.pos_W), np.asarray(cam.target_W))
    world.add_camera(name="head", pos=list(cam.pos_W), quat=_quat(R), fovy=cam.fovy_deg)


MUJOCO_MESH_SUFFIXES = (".obj", ".stl", ".msh")  # the mesh files MuJoCo reads
_COMPILER_DEFAULTS = {"strippath": "false", "fusestatic": "false", "discardvisual": "false",
                      "balanceinertia": "true", "angle": "radian", "boundmass": "1e-4",
                      "boundinertia": "1e-9"}


def hand_spec(hand: HandModel) -> mujoco.MjSpec:
    """The MuJoCo spec of ``hand``'s URDF, for any URDF the estimator takes.

    A shipped hand's URDF (:func:`~graspstate.common.models.hand.shipped_hand_urdf`, with its
    own ``<mujoco>`` compiler element) is read as it is. Any other is rewritten first (in
    memory): mesh files as absolute paths (``package://`` URIs resolved as
    :meth:`HandModel.mesh_file` does; ``strippath`` off), and, where the URDF's own
    ``<mujoco><compiler>`` does not say otherwise, a compiler that keeps every link a body of
    its own name (``fusestatic`` off: contacts name the URDF's links), keeps the visuals, and
    bounds the masses and inertias (1e-4 kg, 1e-9 kg m^2) of links with no ``<inertial>``.
    Visual meshes MuJoCo cannot read (e.g. ``.dae``) are dropped, with a warning; such a
    collision mesh is an error naming the link (``ValueError``).
    """
    if shipped_hand_urdf(hand.urdf_path.name) == hand.urdf_path.resolve():
        return mujoco.MjSpec.from_file(str(hand.urdf_path))
    root = ET.parse(hand.urdf_path).getroot()
    meshes = [(lk, kind, el, m) for lk in root.findall("link")
              for kind in ("collision", "visual") for el in lk.findall(kind)
              for m in el.iter("mesh")]
    for lk, kind, el, m in meshes:
        link = lk.get("name", "")
        name = m.get("filename", "")
        found = hand.mesh_file(name)
        if (found is None or not found.is_file()
                or found.suffix.lower() not in MUJOCO_MESH_SUFFIXES):
            what = "not found" if found is None or not found.is_file() else (
                f"a {found.suffix} file; MuJoCo reads {', '.join(MUJOCO_MESH_SUFFIXES)}")
            if kind == "collision":
                raise ValueError(f"{hand.urdf_path}: link {link!r}: collision mesh {name!r} "
                                 f"is {what}: convert it for the simulator")
            _LOG.warning("%s: link %r: visual mesh %r is %s: not shown in the simulation",
                         hand.urdf_path.name, link, name, what)
            lk.remove(el)
            continue
        m.set("filename", str(found.resolve()))
    mj = root.find("mujoco")
    if mj is None:
        mj = ET.SubElement(root, "mujoco")
    compiler = mj.find("compiler")
    if compiler is None:
        compiler = ET.SubElement(mj, "compiler")
    for key, value in _COMPILER_DEFAULTS.items():
        compiler.set(key, compiler.get(key, value))
    compiler.set("strippath", "false")  # the mesh paths are absolute now
    return mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))


def build_scene(scene: SceneSpec, realism: rl.RealismConfig | None = None,
                realism_rng: np.random.Generator | None = None,
                appearance_rng: np.random.Generator | None = None,
                hand: HandModel | None = None) -> Scene:
    """Compile the MuJoCo model of ``scene`` and find the indices the simulation uses.

    ``realism`` (default ``none``) draws with ``realism_rng`` how the simulated hand and object
    differ from the models; with its appearance knobs on, ``appearance_rng`` draws the object
    print, table texture and distractor (:mod:`graspstate.services.sim.appearance`). ``hand``
    is the model of ``scene.hand_urdf`` if the caller has loaded it already.
    """
    hand = hand or HandModel.from_urdf(scene.hand_urdf)
    obj = ObjectModel.load(scene.object_name)
    cfg = realism or rl.LEVELS["none"]
    half_extent = 0.5 * float(np.min(np.ptp(np.asarray(obj.mesh_vertices), axis=0)))
    model_points = np.asarray(obj.mesh_vertices, float)
    draw = rl.draw(cfg, realism_rng or np.random.default_rng(0), hand.nq,
                   half_extent).with_base(scene.X_WO[:3, :3], model_points)
    if obj.tags:  # tags: flat stickers, no shape error under them (half diagonal + 3 mm)
        draw = draw.with_flat_spots(np.array([np.asarray(t.X_OT)[:3, 3] for t in obj.tags]),
                                    np.array([0.71 * t.size_m + 0.003 for t in obj.tags]))
    # Set the simulated object down where the model's lowest point was (a scaled object would
    # start inside the table or above it).
    up_O = scene.X_WO[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    lift = float(np.min(model_points @ up_O) - np.min(draw.deform(model_points) @ up_O))
    if lift != 0.0:
        X_WO = scene.X_WO.copy()
        X_WO[2, 3] += lift
        scene = dataclasses.replace(scene, X_WO=X_WO)
    spec = hand_spec(hand)
    spec.modelname = f"graspstate_{Path(scene.object_name).name}"  # a name or a folder
    _add_hand(spec, hand, scene.torque_scale)
    _perturb_links(spec, hand, draw.link_length_error_m)
    root = spec.worldbody.first_body()
    _add_arm(spec, root, scene.X_WP)
    friction = obj.friction if scene.object_friction is None else scene.object_friction
    tag_poses = _add_object(spec, obj, scene.X_WO, friction, draw)
    _add_environment(spec, scene)
    if cfg.object_print or cfg.table_texture or cfg.distractor:
        from graspstate.services.sim.appearance import AppearanceConfig, add_appearance
        draw.appearance.update(add_appearance(
            spec, obj, scene.X_WO, scene.camera, appearance_rng or np.random.default_rng(1),
            AppearanceConfig(object_print=cfg.object_print, table_texture=cfg.table_texture,
                             distractor=cfg.distractor)))
    model = spec.compile()

    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    joints = [jid(n) for n in hand.joint_names]
    if min(joints) < 0:
        raise ValueError(f"{scene.hand_urdf}: MuJoCo lost joints of the URDF")
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root.name)
    obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    hand_links = {b: model.body(b).name for b in range(model.nbody)
                  if b != obj_body and b != 0 and model.body_rootid[b] == palm}
    return Scene(
        model=model, spec=scene, hand=hand, obj=obj,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in joints]),
        dof_adr=np.array([model.jnt_dofadr[j] for j in joints]),
        actuator_ids=np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_pos")
                               for n in hand.joint_names]),
        palm_body=palm, palm_qpos_adr=int(model.jnt_qposadr[jid("palm_free")]),
        arm_mocap=int(model.body_mocapid[model.body("arm").id]),
        object_body=obj_body,
        object_qpos_adr=int(model.jnt_qposadr[jid("object_free")]),
        camera_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "head"),
        K=intrinsics(scene.camera.width, scene.camera.height, scene.camera.fovy_deg),
        q_init=np.array([scene.posture_init.get(n, 0.0) for n in hand.joint_names]),
        realism=draw, tag_X_OT=tuple(tag_poses), hand_body_link=hand_links,
    )
