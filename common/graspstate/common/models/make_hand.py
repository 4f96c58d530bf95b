"""Generate the project hand URDF (and a small test gripper) with convex collision meshes.

Run ``python -m graspstate.common.models.make_hand [--out DIR]``: writes ``graspstate_hand.urdf``
and ``meshes/*.obj`` into the package folder ``graspstate/common/models/hand/`` (by default).
Deterministic: the same code gives byte-identical files.

The hand: a palm, a thumb and three fingers (index, middle, ring), sized like a human hand, four
revolute joints per digit (16 joints). Root link ``palm`` is the palm frame P (see
:mod:`graspstate.common.frames`): origin at the centre of the palm block, x from the wrist towards
the fingers, z out of the inner face (where a held object sits), y = z × x. It is a right hand:
the thumb sits on the -y side, near the wrist.

- Fingers: ``<f>_abd`` about the palm normal, then ``<f>_mcp``, ``<f>_pip``, ``<f>_dip`` whose
  positive rotation curls the finger towards +z. At q = 0 the fingers are straight along +x.
- Thumb: its CMC joint sits at the palm's -y edge, level with the palm centre (x 0) and 12 mm
  towards the inner face (P (0, -44, 12) mm). At q = 0 it lies in the palm plane pointing out of
  the -y edge (11 deg towards the fingers), pad facing +x. ``thumb_cmc_rot`` (about -x_P, -0.2 to
  2.4 rad) is palmar abduction / opposition: it swings the thumb out of the palm plane in front
  of the palm (1.57: standing along +z_P) and over it (above 1.57, leaning towards +y), the pad
  kept facing the fingertips; ``thumb_cmc_flex`` (-0.6 to 1.2), ``thumb_mcp`` (-0.3 to 1.2) and
  ``thumb_ip`` (-0.3 to 1.4) curl it towards its pad. The tests show that its pad meets the
  index and middle fingertip pads 60+ mm out from the palm's inner face, and that it wraps a
  6.5 cm bottle against the fingers and the palm.

Every link is the convex hull of a few spheres (rounded boxes, domed fingertips), built in the link
frame, which is the frame of the joint that moves it: the segment starts at the joint and runs
along the link's +x. Inertias are those of the hull at a uniform density (light plastic).
"""

from __future__ import annotations

import argparse
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from graspstate.common.log import get_logger, setup_logging
from graspstate.common.resources import package_path

_LOG = get_logger("models.make_hand")
OUT_DIR = package_path("graspstate.common.models") / "hand"
HAND_URDF_NAME = "graspstate_hand.urdf"
GRIPPER_URDF_NAME = "graspstate_gripper.urdf"
DENSITY_KG_M3 = 1100.0
GAP_M = 0.0005  # each segment stops this short of its joints, so neighbours do not touch at q = 0
FLEX_AXIS = (0.0, -1.0, 0.0)  # positive rotation about -y takes +x towards +z: curls to the palm


@dataclass(frozen=True)
class LinkSpec:
    """A link: the convex hull of spheres (centres (m) in the link frame, radii (m)).

    ``collision`` may hold several hulls (one collision element each); ``primitives`` are URDF
    primitive collisions ``(kind, attributes, xyz, rpy)`` (used by the test gripper).
    """

    name: str
    collision: tuple[tuple[tuple[tuple[float, float, float], float], ...], ...] = ()
    primitives: tuple[tuple[str, dict[str, str], tuple[float, ...], tuple[float, ...]], ...] = ()
    mesh_scale: float = 1.0


@dataclass(frozen=True)
class JointSpec:
    """A URDF joint: origin ``xyz`` (m), ``rpy`` (rad) in the parent link; ``axis`` in the child."""

    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0  # N m (revolute) or N (prismatic)
    velocity: float = 3.0  # rad/s or m/s


@dataclass(frozen=True)
class RobotSpec:
    name: str
    links: tuple[LinkSpec, ...]
    joints: tuple[JointSpec, ...]


# ---------------------------------------------------------------------------------------------
# Geometry: hulls of spheres
# ---------------------------------------------------------------------------------------------

def _sphere_directions(step_deg: float = 30.0) -> np.ndarray:
    """Unit directions on a latitude-longitude grid that contains the six axis directions."""
    n_pol = round(180.0 / step_deg)
    n_az = round(360.0 / step_deg)
    dirs = [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)]
    for i in range(1, n_pol):
        th = math.pi * i / n_pol
        for j in range(n_az):
            ph = 2.0 * math.pi * j / n_az
            dirs.append((math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)))
    return np.array(dirs)


def sphere_hull(spheres: tuple[tuple[tuple[float, float, float], float], ...]
                ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) and outward triangles (M, 3) of the convex hull of the spheres."""
    dirs = _sphere_directions()
    pts = np.concatenate([np.asarray(c) + r * dirs for c, r in spheres])
    # Round before the hull so that coplanar face points are exactly coplanar (deterministic).
    pts = np.unique(np.round(pts, 9), axis=0)
    hull = ConvexHull(pts)
    used = np.sort(hull.vertices)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    verts = pts[used]
    faces = remap[hull.simplices]
    centre = verts.mean(axis=0)
    for k, f in enumerate(faces):
        a, b, c = verts[f]
        if np.dot(np.cross(b - a, c - a), a - centre) < 0.0:
            faces[k] = f[[0, 2, 1]]
    return verts, faces


def rounded_box(lo: tuple[float, float, float], hi: tuple[float, float, float], r_lo: float,
                r_hi: float | None = None) -> tuple[tuple[tuple[float, float, float], float], ...]:
    """Spheres whose hull is the box ``[lo, hi]`` (m) with edges rounded by ``r_lo`` at the -x end
    and ``r_hi`` at the +x end (a dome when ``r_hi`` is half the thickness)."""
    r_hi = r_lo if r_hi is None else r_hi
    out = []
    for x, r in ((lo[0] + r_lo, r_lo), (hi[0] - r_hi, r_hi)):
        ys = sorted({lo[1] + r, hi[1] - r})
        zs = sorted({lo[2] + r, hi[2] - r})
        out += [((x, y, z), r) for y in ys for z in zs]
    return tuple(out)


def segment(length: float, width: float, thick: float, r_base: float,
            r_tip: float | None = None) -> tuple[tuple[tuple[float, float, float], float], ...]:
    """A finger segment from its joint along +x: ``length`` x ``width`` (y) x ``thick`` (z), m."""
    return rounded_box((GAP_M, -width / 2, -thick / 2), (length - GAP_M, width / 2, thick / 2),
                       r_base, r_tip)


# ---------------------------------------------------------------------------------------------
# The hand
# ---------------------------------------------------------------------------------------------

PALM_SIZE_M = (0.090, 0.085, 0.025)  # x (wrist to fingers), y (width), z (thickness)
FINGER_WIDTH_M = 0.018
FINGER_THICK_M = 0.018
KNUCKLE_M = 0.009  # abduction axis to flexion axis
FINGER_SEGMENTS_M = (0.045, 0.028, 0.022)  # proximal, middle, distal
FINGER_ROOTS = {"index": (-0.025, -0.06), "middle": (0.0, 0.0), "ring": (0.025, 0.06)}  # y (m), yaw
THUMB_ROOT_M = (0.0, -0.044, 0.012)  # thumb_cmc_rot origin in P (the CMC joint), m
THUMB_YAW_RAD = 0.2  # at q = 0 the thumb points this far forward (towards +x) from -y_P
THUMB_LIFT_AXIS_P = (-1.0, 0.0, 0.0)  # thumb_cmc_rot axis in P: lifts the thumb towards +z
THUMB_ROT_LIMITS = (-0.2, 2.4)
THUMB_CMC_AXIS = FLEX_AXIS  # in the metacarpal frame
THUMB_CMC_LIMITS = (-0.6, 1.2)
THUMB_MCP_LIMITS = (-0.3, 1.2)
THUMB_IP_LIMITS = (-0.3, 1.4)
THUMB_SEGMENTS_M = (0.012, 0.042, 0.032, 0.026)  # base, metacarpal, proximal, distal
THUMB_WIDTH_M = 0.020


def _finger(name: str, y: float, yaw: float) -> tuple[list[LinkSpec], list[JointSpec]]:
    lp, lm, ld = FINGER_SEGMENTS_M
    w, t = FINGER_WIDTH_M, FINGER_THICK_M
    links = [
        LinkSpec(f"{name}_knuckle", (segment(KNUCKLE_M, w, t, 0.004),)),
        LinkSpec(f"{name}_proximal", (segment(lp, w, t, 0.005),)),
        LinkSpec(f"{name}_middle", (segment(lm, w, t, 0.005),)),
        LinkSpec(f"{name}_distal", (segment(ld, w, t, 0.005, 0.0085),)),
    ]
    x0 = PALM_SIZE_M[0] / 2 + 0.002
    joints = [
        JointSpec(f"{name}_abd", "revolute", "palm", f"{name}_knuckle", (x0, y, 0.0),
                  (0.0, 0.0, yaw), (0.0, 0.0, 1.0), -0.35, 0.35, 2.0),
        JointSpec(f"{name}_mcp", "revolute", f"{name}_knuckle", f"{name}_proximal",
                  (KNUCKLE_M, 0.0, 0.0), axis=FLEX_AXIS, lower=-0.26, upper=1.57, effort=5.0),
        JointSpec(f"{name}_pip", "revolute", f"{name}_proximal", f"{name}_middle",
                  (lp, 0.0, 0.0), axis=FLEX_AXIS, lower=0.0, upper=1.75, effort=3.0),
        JointSpec(f"{name}_dip", "revolute", f"{name}_middle", f"{name}_distal",
                  (lm, 0.0, 0.0), axis=FLEX_AXIS, lower=0.0, upper=1.4, effort=2.0),
    ]
    return links, joints


def thumb_base_frame() -> tuple[np.ndarray, tuple[float, float, float]]:
    """``R_PB`` (3x3) of the thumb's base frame B at q = 0 and the ``thumb_cmc_rot`` axis in B.

    B: x along the thumb (out of the palm's -y edge, ``THUMB_YAW_RAD`` towards the fingers), z the
    pad normal (in the palm plane, facing the fingers' side), y = z x x = -z_P.
    """
    c, s = math.cos(THUMB_YAW_RAD), math.sin(THUMB_YAW_RAD)
    x_B = np.array([s, -c, 0.0])
    z_B = np.array([c, s, 0.0])
    R = np.column_stack([x_B, np.cross(z_B, x_B), z_B])
    axis = R.T @ np.asarray(THUMB_LIFT_AXIS_P, float)
    axis /= np.linalg.norm(axis)
    return R, (float(axis[0]), float(axis[1]), float(axis[2]))


def _thumb() -> tuple[list[LinkSpec], list[JointSpec]]:
    from graspstate.common.frames import rpy_from_matrix
    lb, lmc, lp, ld = THUMB_SEGMENTS_M
    w, t = THUMB_WIDTH_M, FINGER_THICK_M + 0.002
    links = [
        LinkSpec("thumb_base", (segment(lb, w, t, 0.005),)),
        LinkSpec("thumb_metacarpal", (segment(lmc, w, t, 0.006),)),
        LinkSpec("thumb_proximal", (segment(lp, w, t, 0.006),)),
        LinkSpec("thumb_distal", (segment(ld, w, t, 0.006, 0.0095),)),
    ]
    R_PB, rot_axis = thumb_base_frame()
    rpy = tuple(round(float(v), 12) + 0.0 for v in rpy_from_matrix(R_PB))
    joints = [
        # Palmar abduction / opposition: lifts the thumb out of the palm plane in front of it.
        JointSpec("thumb_cmc_rot", "revolute", "palm", "thumb_base", THUMB_ROOT_M,
                  (rpy[0], rpy[1], rpy[2]), rot_axis, *THUMB_ROT_LIMITS, 3.0),
        JointSpec("thumb_cmc_flex", "revolute", "thumb_base", "thumb_metacarpal", (lb, 0.0, 0.0),
                  axis=THUMB_CMC_AXIS, lower=THUMB_CMC_LIMITS[0], upper=THUMB_CMC_LIMITS[1],
                  effort=5.0),
        JointSpec("thumb_mcp", "revolute", "thumb_metacarpal", "thumb_proximal", (lmc, 0.0, 0.0),
                  axis=FLEX_AXIS, lower=THUMB_MCP_LIMITS[0], upper=THUMB_MCP_LIMITS[1],
                  effort=4.0),
        JointSpec("thumb_ip", "revolute", "thumb_proximal", "thumb_distal", (lp, 0.0, 0.0),
                  axis=FLEX_AXIS, lower=THUMB_IP_LIMITS[0], upper=THUMB_IP_LIMITS[1], effort=2.0),
    ]
    return links, joints


def hand_spec() -> RobotSpec:
    """The project hand (see the module docstring for frames and joints)."""
    hx, hy, hz = (s / 2 for s in PALM_SIZE_M)
    links = [LinkSpec("palm", (rounded_box((-hx, -hy, -hz), (hx, hy, hz), 0.006),))]
    joints: list[JointSpec] = []
    parts = [_thumb()] + [_finger(n, y, yaw) for n, (y, yaw) in FINGER_ROOTS.items()]
    for ls, js in parts:
        links += ls
        joints += js
    return RobotSpec("graspstate_hand", tuple(links), tuple(joints))


def gripper_spec() -> RobotSpec:
    """A small parallel gripper that shares nothing with the hand: a continuous roll joint, two
    prismatic fingers, a fixed link, primitive (box, cylinder, sphere) and scaled mesh collisions,
    a link with two collision elements and a link without collision geometry."""
    base = LinkSpec("base", (rounded_box((-0.03, -0.04, -0.015), (0.03, 0.04, 0.015), 0.004),),
                    primitives=(("cylinder", {"radius": "0.02", "length": "0.03"},
                                 (-0.045, 0.0, 0.0), (0.0, math.pi / 2, 0.0)),))
    # The mesh is written at half size and scaled back in the URDF (exercises <mesh scale>).
    carriage = LinkSpec("carriage", (rounded_box((0.0, -0.03, -0.01), (0.04, 0.03, 0.01), 0.004),
                                     rounded_box((0.0, -0.04, -0.01), (0.01, 0.04, 0.01), 0.003)),
                        mesh_scale=2.0)
    mount = LinkSpec("mount", primitives=(("box", {"size": "0.01 0.02 0.02"},
                                           (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),))
    left = LinkSpec("finger_left", (rounded_box((0.0, -0.005, -0.008), (0.05, 0.005, 0.008),
                                                0.003),),
                    primitives=(("sphere", {"radius": "0.006"}, (0.05, 0.0, 0.0), (0, 0, 0)),))
    right = LinkSpec("finger_right", (rounded_box((0.0, -0.005, -0.008), (0.05, 0.005, 0.008),
                                                  0.003),))
    tcp = LinkSpec("tcp")
    joints = (
        JointSpec("roll", "continuous", "base", "carriage", (0.035, 0.0, 0.0), axis=(1, 0, 0),
                  effort=2.0),
        JointSpec("mount_fix", "fixed", "carriage", "mount", (0.01, 0.0, 0.02), (0.3, 0.0, 0.0)),
        JointSpec("left_slide", "prismatic", "carriage", "finger_left", (0.04, 0.01, 0.0),
                  (0.0, 0.0, 0.2), (0, 1, 0), 0.0, 0.03, 40.0, 0.1),
        JointSpec("right_slide", "prismatic", "carriage", "finger_right", (0.04, -0.01, 0.0),
                  axis=(0, -1, 0), lower=0.0, upper=0.03, effort=40.0, velocity=0.1),
        JointSpec("tcp_fix", "fixed", "carriage", "tcp", (0.09, 0.0, 0.0)),
    )
    # Declared out of tree order on purpose: the loader must not rely on the file's order.
    return RobotSpec("graspstate_gripper", (base, right, carriage, left, mount, tcp), joints)


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

def _fmt(values: tuple[float, ...] | list[float] | np.ndarray) -> str:
    # Fixed precision and no "-0" keep the files byte-identical between runs and platforms.
    return " ".join(f"{v + 0.0:.9g}" if abs(v) > 1e-12 else "0" for v in values)


def write_obj(path: Path, verts: np.ndarray, faces: np.ndarray, comment: str) -> None:
    """A triangle OBJ (m), 1-based indices."""
    lines = [f"# {comment}", f"# {len(verts)} vertices, {len(faces)} triangles"]
    lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def _primitive_mesh(kind: str, attrs: dict[str, str], X: np.ndarray) -> trimesh.Trimesh:
    if kind == "box":
        m = trimesh.creation.box(extents=[float(v) for v in attrs["size"].split()])
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=float(attrs["radius"]), height=float(attrs["length"]))
    elif kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=float(attrs["radius"]))
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    m.apply_transform(X)
    return m


def _xyz_rpy_matrix(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> np.ndarray:
    from graspstate.common.frames import matrix_from_rpy, pose
    return pose(matrix_from_rpy(rpy), xyz)


def _inertial(parent: ET.Element, meshes: list[trimesh.Trimesh]) -> None:
    """Mass (kg), centre of mass and inertia about it (kg m^2), in the link frame."""
    el = ET.SubElement(parent, "inertial")
    if meshes:
        body = trimesh.util.concatenate(meshes)
        assert isinstance(body, trimesh.Trimesh)  # a list of meshes joins into one mesh
        body.density = DENSITY_KG_M3
        mass, com, inertia = float(body.mass), body.center_mass, body.moment_inertia.copy()
        # Round-off in the products of inertia would make the file differ between platforms.
        inertia[np.abs(inertia) < 1e-9 * np.abs(inertia).max()] = 0.0
        com = np.where(np.abs(com) < 1e-12, 0.0, com)
    else:  # a frame-only link: a token mass keeps simulators happy
        mass, com, inertia = 1e-4, np.zeros(3), np.eye(3) * 1e-9
    ET.SubElement(el, "origin", xyz=_fmt(com), rpy="0 0 0")
    ET.SubElement(el, "mass", value=f"{mass:.9g}")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    ij = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    ET.SubElement(el, "inertia", {n: _fmt([inertia[i, j]]) for n, (i, j) in zip(names, ij,
                                                                               strict=True)})


def _link(robot: ET.Element, spec: LinkSpec, mesh_dir: Path) -> int:
    """Write one link's meshes and element; returns the largest hull vertex count."""
    el = ET.SubElement(robot, "link", name=spec.name)
    meshes: list[trimesh.Trimesh] = []
    geoms: list[tuple[ET.Element, tuple[float, ...], tuple[float, ...]]] = []
    n_max = 0
    for k, spheres in enumerate(spec.collision):
        verts, faces = sphere_hull(spheres)
        n_max = max(n_max, len(verts))
        meshes.append(trimesh.Trimesh(verts, faces, process=False))
        fname = f"{spec.name}.obj" if len(spec.collision) == 1 else f"{spec.name}_{k}.obj"
        write_obj(mesh_dir / fname, verts / spec.mesh_scale, faces,
                  f"{spec.name}: convex hull, link frame, m (scale {spec.mesh_scale:g} in URDF)")
        g = ET.Element("mesh", filename=f"meshes/{fname}")
        if spec.mesh_scale != 1.0:
            g.set("scale", _fmt([spec.mesh_scale] * 3))
        geoms.append((g, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    for kind, attrs, xyz, rpy in spec.primitives:
        meshes.append(_primitive_mesh(kind, attrs, _xyz_rpy_matrix(xyz, rpy)))
        geoms.append((ET.Element(kind, attrs), xyz, rpy))
    _inertial(el, meshes)
    for tag in ("visual", "collision"):
        for g, xyz, rpy in geoms:
            sub = ET.SubElement(el, tag)
            ET.SubElement(sub, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
            ET.SubElement(sub, "geometry").append(g)
    return n_max


def _joint(robot: ET.Element, j: JointSpec) -> None:
    el = ET.SubElement(robot, "joint", name=j.name, type=j.kind)
    ET.SubElement(el, "parent", link=j.parent)
    ET.SubElement(el, "child", link=j.child)
    ET.SubElement(el, "origin", xyz=_fmt(j.xyz), rpy=_fmt(j.rpy))
    if j.kind == "fixed":
        return
    ET.SubElement(el, "axis", xyz=_fmt(j.axis))
    limit = {"effort": f"{j.effort:g}", "velocity": f"{j.velocity:g}"}
    if j.kind != "continuous":
        limit = {"lower": f"{j.lower:g}", "upper": f"{j.upper:g}", **limit}
    ET.SubElement(el, "limit", limit)
    ET.SubElement(el, "dynamics", damping="0.01", friction="0")


def write_urdf(spec: RobotSpec, out_dir: Path, filename: str) -> Path:
    """Write ``out_dir/filename`` and its meshes under ``out_dir/meshes/`` (relative paths)."""
    mesh_dir = out_dir / "meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    robot = ET.Element("robot", name=spec.name)
    # MuJoCo's URDF importer: keep every link as a body (fusestatic off), keep visuals, resolve
    # the relative mesh paths against the URDF's folder (strippath off, meshdir ".").
    mj = ET.SubElement(robot, "mujoco")
    ET.SubElement(mj, "compiler", meshdir=".", strippath="false", fusestatic="false",
                  discardvisual="false", balanceinertia="true", angle="radian")
    n_max = max(_link(robot, link, mesh_dir) for link in spec.links)
    for j in spec.joints:
        _joint(robot, j)
    ET.indent(robot, space="  ")
    path = out_dir / filename
    path.write_text('<?xml version="1.0"?>\n'
                    "<!-- Generated by graspstate.common.models.make_hand: do not edit. -->\n"
                    + ET.tostring(robot, encoding="unicode") + "\n")
    _LOG.info("wrote %s: %d links, %d joints, hulls of at most %d vertices", path,
              len(spec.links), sum(j.kind != "fixed" for j in spec.joints), n_max)
    return path


def write_hand_urdf(out_dir: Path = OUT_DIR) -> Path:
    """Write the project hand; returns the URDF path."""
    return write_urdf(hand_spec(), out_dir, HAND_URDF_NAME)


def write_gripper_urdf(out_dir: Path) -> Path:
    """Write the test gripper (see :func:`gripper_spec`) into ``out_dir``; returns the URDF path."""
    return write_urdf(gripper_spec(), out_dir, GRIPPER_URDF_NAME)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT_DIR, help="output folder")
    parser.add_argument("--gripper", action="store_true", help="also write the test gripper")
    args = parser.parse_args(argv)
    setup_logging()
    write_hand_urdf(args.out)
    if args.gripper:
        write_gripper_urdf(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
