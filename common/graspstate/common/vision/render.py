"""The virtual view: the estimated scene rendered from a camera, headless on the CPU.

Built from the models only (never from a simulator's state): the hand's convex collision hulls
(:class:`~graspstate.common.models.hand.HandModel`) at the bias-corrected joints and the object's
opaque render parts (:class:`~graspstate.common.models.objects.ObjectModel`; see-through parts are
left out: what is behind them shows in a real image) at the estimated ``X_PO``, against an empty
black background. Everything is placed in the palm frame P, which is MuJoCo's world here.

Outputs (:class:`RenderedView`, all (H, W)): grey image (uint8), depth ``z_C`` (m, along the
optical axis; ``inf`` where nothing is), and masks of the object's and of the hand's pixels.

Camera: OpenCV's axes (:mod:`graspstate.common.vision.camera`); MuJoCo's camera looks along its
-z with y up, so ``R_mj = R_cv diag(1, -1, -1)``. Intrinsics: ``fovy`` from ``f_y``; a principal
point off the image centre, or ``f_x != f_y``, is rejected (MuJoCo's pinhole is centred and
square-pixelled here). MuJoCo renders with ``MUJOCO_GL=osmesa`` on a machine without a GPU (the
Makefile exports it). Needs ``mujoco`` (``vision`` extra).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from graspstate.common import frames as fr
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.camera import PinholeCamera

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

F64 = NDArray[np.float64]
_FLIP = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> MuJoCo camera axes
_HAND_RGBA = (0.85, 0.85, 0.85, 1.0)


@dataclass(frozen=True, slots=True)
class RenderedView:
    """One virtual view (module docstring): grey (H, W) uint8, depth (H, W) m, masks (H, W)."""

    gray: NDArray[np.uint8]
    depth_m: F64
    object_mask: NDArray[np.bool_]
    hand_mask: NDArray[np.bool_]


def _hull_faces(points: F64) -> NDArray[np.int32]:
    hull = ConvexHull(points)
    faces = hull.simplices.astype(np.int32)
    # orient each face outwards (MuJoCo shades by winding)
    centre = points.mean(axis=0)
    a, b, c = (points[faces[:, k]] for k in range(3))
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - centre) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


class SceneRenderer:
    """Renders :class:`RenderedView` s of one hand and one object at ``width`` x ``height``."""

    def __init__(self, hand: HandModel, obj: ObjectModel, width: int, height: int) -> None:
        import mujoco

        self.hand, self.obj, self.width, self.height = hand, obj, width, height
        spec = mujoco.MjSpec()
        spec.stat.extent = 1.0
        spec.visual.map.znear = 0.005  # 5 mm (times the extent)
        spec.visual.map.zfar = 20.0
        spec.visual.quality.offsamples = 0  # no multisampling: edges as a camera's sensor gives
        spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
        spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
        world = spec.worldbody
        self._link_bodies: list[str] = []
        for li, link in enumerate(hand.links):
            body = world.add_body(name=f"link{li}", mocap=True)
            for k, verts in enumerate(link.vertices_F):
                if len(verts) < 4:
                    continue
                name = f"link{li}_shape{k}"
                spec.add_mesh(name=name, uservert=np.asarray(verts, float).ravel().tolist(),
                              userface=_hull_faces(np.asarray(verts, float)).ravel().tolist())
                body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=_HAND_RGBA,
                              contype=0, conaffinity=0, group=1)
            self._link_bodies.append(body.name)
        ob = world.add_body(name="object", mocap=True)
        for part in obj.parts:
            if part.transparent:
                continue
            name = f"part_{part.name}"
            spec.add_mesh(name=name, uservert=np.asarray(part.vertices, float).ravel().tolist(),
                          userface=np.asarray(part.faces, np.int32).ravel().tolist())
            ob.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                        rgba=[*part.rgba[:3], 1.0], contype=0, conaffinity=0, group=0)
        world.add_camera(name="view", pos=[0.0, 0.0, 0.0], fovy=45.0)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._object_body = self.model.body("object").id
        self._hand_bodies = np.array([self.model.body(n).id for n in self._link_bodies], int)
        self._mocap_of = {int(b): int(self.model.body_mocapid[b])
                          for b in [*self._hand_bodies, self._object_body]}
        self._geom_body = np.asarray(self.model.geom_bodyid, int)
        self._renderer = mujoco.Renderer(self.model, height, width)
        self._ws = hand.new_workspace()
        self._mujoco = mujoco

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _place(self, body: int, X: F64) -> None:
        m = self._mocap_of[body]
        self.data.mocap_pos[m] = X[:3, 3]
        self.data.mocap_quat[m] = fr.quat_wxyz_from_matrix(X[:3, :3])

    def render(self, camera: PinholeCamera, X_PO: F64, q_rad: F64) -> RenderedView:
        """The view of ``camera`` with the object at ``X_PO`` (4, 4) and the hand at the
        (bias-corrected) joints ``q_rad`` (nq,)."""
        K = camera.K
        if (camera.width, camera.height) != (self.width, self.height):
            raise ValueError(f"camera {camera.camera_id}: {camera.width}x{camera.height}, the "
                             f"renderer is {self.width}x{self.height}")
        if (abs(K[0, 0] - K[1, 1]) > 1e-6 * K[1, 1]
                or abs(K[0, 2] - (self.width - 1) / 2) > 0.5
                or abs(K[1, 2] - (self.height - 1) / 2) > 0.5):
            raise ValueError(f"camera {camera.camera_id}: the renderer needs f_x = f_y and the "
                             f"principal point at the image centre, got K = {K.tolist()}")
        mj = self._mujoco
        self.model.cam_fovy[0] = math.degrees(2.0 * math.atan(self.height / 2.0 / K[1, 1]))
        self.model.cam_pos[0] = camera.X_PC[:3, 3]
        self.model.cam_quat[0] = fr.quat_wxyz_from_matrix(camera.X_PC[:3, :3] @ _FLIP)
        for body, X_PF in zip(self._hand_bodies, self.hand.link_poses(q_rad, self._ws),
                              strict=True):
            self._place(int(body), X_PF)
        self._place(self._object_body, np.asarray(X_PO, dtype=float))
        mj.mj_forward(self.model, self.data)
        r = self._renderer
        r.update_scene(self.data, camera="view")
        rgb = r.render()
        r.enable_depth_rendering()
        depth = np.asarray(r.render(), dtype=float).copy()
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = seg[:, :, 0].astype(int)
        hit = (geom >= 0) & (seg[:, :, 1] == int(mj.mjtObj.mjOBJ_GEOM))
        body = np.where(hit, self._geom_body[np.clip(geom, 0, None)], -1)
        depth[~hit] = np.inf
        gray = (0.299 * rgb[:, :, 0] + 0.587 * rgb[:, :, 1] + 0.114 * rgb[:, :, 2])
        return RenderedView(gray.astype(np.uint8), depth, body == self._object_body,
                            np.isin(body, self._hand_bodies))
