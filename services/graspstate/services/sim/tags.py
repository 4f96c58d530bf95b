"""AprilTag (tag36h11) textures on the simulated objects.

A tag is drawn as a textured square (visual only) in the tag frame T of the object model: T has
its origin at the tag centre, x right and y down as the printed tag is seen from the front, z into
the object. The square covers the white quiet zone too (10 cells of the 8-cell black border), so
its edge is ``size_m * 10 / 8``; it floats ``TAG_LIFT_M`` outside the tag plane so that it is
drawn over the white patch of the object.

Texture orientation (checked by rendering and detecting in ``tests/services/test_sim.py``): texture
coordinate (u, v) = (0, 0) is the first pixel of the first image row, which is the top-left of the
printed tag, so (u, v) = (x_T / L + 1/2, y_T / L + 1/2) for the square's edge L. With it the
detected corners come out where the model's ``corners_O`` project.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from graspstate.common.vision import apriltag

TAG36H11_CELLS = 8  # black border included
QUIET_CELLS = 1  # white cells each side
TAG_LIFT_M = 0.0003
PX_PER_CELL = 16


def tag_image(tag_id: int, px_per_cell: int = PX_PER_CELL) -> NDArray[np.uint8]:
    """The printed tag36h11 ``tag_id`` with its white quiet zone: (10 k, 10 k) grey image.

    Drawn by libapriltag itself: OpenCV 5.1's ``cv2.aruco`` APRILTAG_36h11 markers are the
    official images turned by 180 degrees, which would put the detected corners two places round
    from the model's ``corners_O``.
    """
    return apriltag.tag_image(int(tag_id), px_per_cell=px_per_cell)


def _quad_in(X_OT: NDArray[np.float64], edge_m: float) -> NDArray[np.float64]:
    """Vertices (4, 3) in O of the square of edge ``edge_m`` in the tag plane, lifted outwards;
    order: top-left, top-right, bottom-right, bottom-left as printed."""
    h = 0.5 * edge_m
    v_T = np.array([[-h, -h, -TAG_LIFT_M], [h, -h, -TAG_LIFT_M], [h, h, -TAG_LIFT_M],
                    [-h, h, -TAG_LIFT_M]])
    return v_T @ X_OT[:3, :3].T + X_OT[:3, 3]


def add_tag(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, tag_id: int, size_m: float,
            X_OT: NDArray[np.float64], group: int = 1) -> mujoco.MjsGeom:
    """Add the texture, material, mesh and a visual-only geom of one tag to ``body`` (frame O)."""
    img = tag_image(tag_id)
    tex = spec.add_texture(name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           width=img.shape[1], height=img.shape[0], nchannel=3)
    tex.data = np.repeat(img[:, :, None], 3, axis=2).tobytes()
    mat = spec.add_material(name=f"{name}_mat", specular=0.1, shininess=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    edge = size_m * (TAG36H11_CELLS + 2 * QUIET_CELLS) / TAG36H11_CELLS
    mesh = spec.add_mesh(name=f"{name}_mesh")
    mesh.uservert = _quad_in(np.asarray(X_OT, float), edge).ravel().tolist()
    mesh.usertexcoord = [0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0]
    # Winding makes the face normal -z_T, out of the object, towards a viewer of the tag.
    faces = [0, 2, 1, 0, 3, 2]
    mesh.userface = faces
    mesh.userfacetexcoord = faces
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # a flat square has no volume
    return body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh.name,
                         material=mat.name, contype=0, conaffinity=0, group=group, mass=0.0,
                         density=0.0)
