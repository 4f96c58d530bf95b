"""Small synthetic grasp scenes for the EKF tests: URDF hands and box objects written to a folder.

- :func:`write_box_object`: a box object (one convex piece) in the layout ObjectModel loads.
- :func:`write_parallel_gripper`: two prismatic fingers closing along y on an object at the origin
  (``left_slide`` moves the left finger's inner face to ``y = +q``, ``right_slide`` the right
  one's to ``y = -q``), no palm geometry.
- :func:`write_bias_fixture`: six fixed sphere pads holding a 4 cm box at the origin (three under
  it, two behind, one beside: they fix its pose), plus three one-joint fingers whose sphere tips
  touch the box's free faces at ``q = 0`` (tip motion per joint rate along the face normal:
  ``TIP_ARM_M`` m/rad). Every joint bias is then observable from the contacts.

Grasps of the shipped hand and SceneInit messages come from
:mod:`graspstate.common.grasp_synthesis`, shared with ``graspstate bench``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

BOX_HALF_M = 0.02
TIP_ARM_M = 0.05
TIP_RADIUS_M = 0.005


def write_box_object(folder: Path, half_m: tuple[float, float, float] = (BOX_HALF_M,) * 3,
                     name: str = "box") -> Path:
    """A box object (half sizes in m, centred at O) in ``folder``; returns its directory."""
    d = folder / name
    (d / "parts").mkdir(parents=True, exist_ok=True)
    (d / "pieces").mkdir(exist_ok=True)
    hx, hy, hz = half_m
    v = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1)
                  for sz in (-1, 1)])
    # Outward triangles of the box with vertex index 4 * ix + 2 * iy + iz.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    text = "".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in v)
    text += "".join(f"f {a + 1} {b + 1} {c + 1}\nf {a + 1} {c + 1} {e + 1}\n"
                    for a, b, c, e in quads)
    for rel in ("mesh.obj", "parts/body.obj", "pieces/piece_00.obj"):
        (d / rel).write_text(text)
    info = {"name": name, "mass_kg": 0.2, "friction": 0.5,
            "parts": [{"name": "body", "file": "parts/body.obj", "rgba": [0.8, 0.2, 0.2, 1.0],
                       "transparent": False}],
            "pieces": ["pieces/piece_00.obj"], "tags": []}
    (d / "object.json").write_text(json.dumps(info))
    return d


def _box(xyz: tuple[float, ...], size: tuple[float, ...]) -> str:
    return (f'<collision><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><geometry>'
            f'<box size="{size[0]} {size[1]} {size[2]}"/></geometry></collision>')


def _inertial() -> str:
    return ('<inertial><mass value="0.05"/>'
            '<inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>')


def write_parallel_gripper(folder: Path) -> Path:
    """The parallel two-finger gripper (see the module docstring); returns the URDF path."""
    finger = (0.03, 0.01, 0.03)
    urdf = f"""<?xml version="1.0"?>
<robot name="parallel_gripper">
  <link name="palm">{_inertial()}</link>
  <link name="left">{_inertial()}{_box((0, 0.005, 0), finger)}</link>
  <link name="right">{_inertial()}{_box((0, -0.005, 0), finger)}</link>
  <joint name="left_slide" type="prismatic"><parent link="palm"/><child link="left"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.06" effort="50" velocity="0.2"/></joint>
  <joint name="right_slide" type="prismatic"><parent link="palm"/><child link="right"/>
    <axis xyz="0 -1 0"/><limit lower="0" upper="0.06" effort="50" velocity="0.2"/></joint>
</robot>
"""
    path = folder / "parallel_gripper.urdf"
    path.write_text(urdf)
    return path


def _finger(name: str, joint_xyz: tuple[float, ...], axis: tuple[float, ...],
            rod_dir: tuple[float, ...]) -> str:
    """A link whose sphere tip sits ``TIP_ARM_M`` from its joint along ``rod_dir``."""
    tip = tuple(TIP_ARM_M * c for c in rod_dir)
    r = TIP_RADIUS_M
    return f"""
  <link name="{name}">{_inertial()}<collision><origin xyz="{tip[0]} {tip[1]} {tip[2]}"/>
    <geometry><sphere radius="{r}"/></geometry></collision></link>
  <joint name="{name}_joint" type="revolute"><parent link="palm"/><child link="{name}"/>
    <origin xyz="{joint_xyz[0]} {joint_xyz[1]} {joint_xyz[2]}"/>
    <axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>
    <limit lower="-1" upper="1" effort="5" velocity="2"/></joint>"""


def _sphere_link(name: str, xyz: tuple[float, ...], r: float) -> str:
    return (f'\n  <link name="{name}">{_inertial()}<collision><origin xyz="{xyz[0]} {xyz[1]} '
            f'{xyz[2]}"/><geometry><sphere radius="{r}"/></geometry></collision></link>'
            f'\n  <joint name="{name}_fix" type="fixed"><parent link="palm"/>'
            f'<child link="{name}"/></joint>')


def write_bias_fixture(folder: Path) -> Path:
    """The pads-and-three-fingers fixture (see the module docstring); returns the URDF path."""
    h, r, a = BOX_HALF_M, TIP_RADIUS_M, 0.012
    # Six fixed sphere pads touching the box (three under it, two behind it, one beside it) fix
    # its pose; one link each, as a link yields one contact candidate (its nearest pair).
    pads = {"floor_a": (a, a, -h - r), "floor_b": (-a, a, -h - r), "floor_c": (0.0, -a, -h - r),
            "back_a": (-h - r, a, 0.0), "back_b": (-h - r, -a, 0.0), "side": (0.0, -h - r, 0.0)}
    links = "".join(_sphere_link(n, xyz, r) for n, xyz in pads.items())
    urdf = f"""<?xml version="1.0"?>
<robot name="bias_fixture">
  <link name="palm">{_inertial()}</link>{links}
  {_finger("f_y", (0.0, h + r, TIP_ARM_M), (1, 0, 0), (0, 0, -1))}
  {_finger("f_z", (TIP_ARM_M, 0.0, h + r), (0, 1, 0), (-1, 0, 0))}
  {_finger("f_x", (h + r, TIP_ARM_M, 0.0), (0, 0, 1), (0, -1, 0))}
</robot>
"""
    path = folder / "bias_fixture.urdf"
    path.write_text(urdf)
    return path
