"""Geometry for Foxglove: meshes and contact arrows (``SceneUpdate``), projection into the camera
and image overlays (``ImageAnnotations``). Pure functions of graspstate models and messages.

Frames and units (see :mod:`graspstate.common.frames`): points in P (palm) or O (object) in
metres, pixels in OpenCV convention (the centre of pixel ``(col, row)`` is ``(u, v) = (col,
row)``), the camera frame C in OpenCV axes (x right, y down, z forward, as Foxglove's camera
frames). Foxglove frame ids are named in :mod:`graspstate.services.foxglove.core`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    Duration,
    ImageAnnotations,
    Point2,
    Point3,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextAnnotation,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import ConvexHull, QhullError

from graspstate.common import frames as fr
from graspstate.common.messages import CameraInfo, Contact
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.apriltag import TagDetection

F64 = NDArray[np.float64]
RGBA = tuple[float, float, float, float]

HAND_RGBA: RGBA = (0.72, 0.74, 0.78, 1.0)
TRUTH_RGBA: RGBA = (0.1, 0.85, 0.2, 0.35)  # translucent green
SEEN_CONTACT_RGBA: RGBA = (1.0, 0.55, 0.0, 1.0)  # kinematic contacts (penetrating): orange
TORQUE_CONTACT_RGBA: RGBA = (0.85, 0.1, 0.85, 1.0)  # torque contacts (inferred): magenta
TAG_RGBA: RGBA = (1.0, 0.9, 0.0, 1.0)
FEATURE_RGBA: RGBA = (0.0, 0.9, 0.9, 1.0)  # extracted image features: cyan
MODE_RGBA: dict[str, RGBA] = {
    "rigid": (0.6, 0.6, 0.6, 1.0), "joints": (0.2, 0.5, 1.0, 1.0),
    "joints+torque": (1.0, 0.35, 0.1, 1.0),
}
OTHER_MODE_RGBA: RGBA = (0.6, 0.3, 0.9, 1.0)
ARROW_M_PER_N = 0.002  # contact arrow length per newton of inferred force (20 N: 40 mm)
ARROW_DEFAULT_M = 0.012  # length of a contact without a force
ARROW_MIN_M = 0.005


def mode_rgba(mode: str) -> RGBA:
    """The colour of an estimate stream (3D meshes and image outlines)."""
    return MODE_RGBA.get(mode, OTHER_MODE_RGBA)


def color(rgba: ArrayLike) -> Color:
    """A Foxglove colour from ``(r, g, b, a)`` in 0..1."""
    r, g, b, a = (float(v) for v in np.asarray(rgba, dtype=float).ravel())
    return Color(r=r, g=g, b=b, a=a)


def timestamp(stamp_ns: int) -> Timestamp:
    """A Foxglove timestamp from ``stamp_ns`` (robot clock, ns)."""
    return Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def translation_rotation(X_AB: ArrayLike) -> tuple[Vector3, Quaternion]:
    """Translation (m) and rotation of the homogeneous transform ``X_AB`` (4, 4)."""
    X = np.asarray(X_AB, dtype=float)
    w, x, y, z = fr.quat_wxyz_from_matrix(X[:3, :3]).tolist()
    px, py, pz = X[:3, 3].tolist()
    return Vector3(x=px, y=py, z=pz), Quaternion(x=x, y=y, z=z, w=w)


def pose(X_AB: ArrayLike) -> Pose:
    """The Foxglove pose of the homogeneous transform ``X_AB`` (4, 4), metres."""
    t, q = translation_rotation(X_AB)
    return Pose(position=t, orientation=q)


def triangles(vertices: ArrayLike, faces: ArrayLike, rgba: ArrayLike) -> TriangleListPrimitive:
    """An indexed triangle list: ``vertices`` (n, 3) m in the entity's frame, ``faces`` (m, 3)."""
    v = np.asarray(vertices, dtype=float)
    return TriangleListPrimitive(points=[Point3(x=a, y=b, z=c) for a, b, c in v.tolist()],
                                 color=color(rgba),
                                 indices=[int(i) for i in np.asarray(faces).ravel()])


def hull_faces(points: ArrayLike) -> tuple[F64, NDArray[np.int64]]:
    """The convex hull of ``points`` (n, 3): its vertices and outward-wound triangles."""
    p = np.asarray(points, dtype=float)
    hull = ConvexHull(p)
    faces = hull.simplices.astype(np.int64)
    centre = p[hull.vertices].mean(axis=0)
    a, b, c = (p[faces[:, k]] for k in range(3))
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - centre) < 0.0
    faces[inward] = faces[inward][:, ::-1]
    return p, faces


def entity(stamp_ns: int, frame_id: str, entity_id: str, *,
           triangle_lists: Sequence[TriangleListPrimitive] = (),
           arrows: Sequence[ArrowPrimitive] = (), frame_locked: bool = True) -> SceneEntity:
    """A scene entity in ``frame_id`` that lives until replaced (lifetime 0)."""
    return SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame_id, id=entity_id,
                       lifetime=Duration(0, 0), frame_locked=frame_locked,
                       triangles=list(triangle_lists), arrows=list(arrows))


def object_entity(stamp_ns: int, obj: ObjectModel, frame_id: str,
                  rgba: Sequence[float] | None = None) -> SceneEntity:
    """The object mesh in its frame ``frame_id`` (= O): its render parts in their own colours
    (``rgba`` None), else the whole mesh in ``rgba`` (e.g. translucent for the truth)."""
    if rgba is None:
        prims = [triangles(p.vertices, p.faces, p.rgba) for p in obj.parts]
    else:
        prims = [triangles(obj.mesh_vertices, obj.mesh_faces, rgba)]
    return entity(stamp_ns, frame_id, frame_id, triangle_lists=prims)


def hand_entities(stamp_ns: int, hand: HandModel,
                  frame_of_link: dict[str, str]) -> list[SceneEntity]:
    """One entity per hand link, in the link's frame: the convex hulls the estimator collides
    with (``HandModel.links[i].vertices_F``), so what is drawn is what the contacts see."""
    out = []
    for link in hand.links:
        prims = [triangles(*hull_faces(v), HAND_RGBA) for v in link.vertices_F]
        frame = frame_of_link[link.name]
        out.append(entity(stamp_ns, frame, f"hand/{link.name}", triangle_lists=prims))
    return out


def contact_arrow(c: Contact, rgba: Sequence[float]) -> ArrowPrimitive:
    """An arrow in P whose head is at the object point ``c_o_P``: along the force the link
    applies (``force_N``, length ``ARROW_M_PER_N`` per N) or, without a force, into the object
    along ``-normal_P`` (``ARROW_DEFAULT_M``)."""
    p_o = np.asarray(c.c_o_P, dtype=float)
    force = np.asarray(c.force_N, dtype=float) if c.force_N is not None else None
    norm = float(np.linalg.norm(force)) if force is not None else 0.0
    if force is not None and norm > 1e-9:
        direction, length = force / norm, max(ARROW_MIN_M, ARROW_M_PER_N * norm)
    else:
        direction, length = -np.asarray(c.normal_P, dtype=float), ARROW_DEFAULT_M
    X = fr.pose(_frame_with_x(direction), p_o - length * direction)
    return ArrowPrimitive(pose=pose(X), shaft_length=0.7 * length, shaft_diameter=0.0015,
                          head_length=0.3 * length, head_diameter=0.004, color=color(rgba))


def _frame_with_x(x: F64) -> F64:
    """A rotation whose x axis is the unit vector ``x``."""
    x = x / np.linalg.norm(x)
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def is_seen(c: Contact) -> bool:
    """A kinematic contact (the link penetrates the estimate) rather than a torque contact (a gap,
    inferred from the joint torques); the estimator's own split (``touch_distance_m`` 0)."""
    return c.distance_m < 0.0


def contacts_entity(stamp_ns: int, entity_id: str, contacts: Sequence[Contact],
                    rgba: Sequence[float] | None = None) -> SceneEntity:
    """Arrows for ``contacts`` in the palm frame; colour ``rgba``, or by kind (kinematic orange,
    torque magenta) when None."""
    arrows = [contact_arrow(c, rgba if rgba is not None else
                            SEEN_CONTACT_RGBA if is_seen(c) else TORQUE_CONTACT_RGBA)
              for c in contacts]
    return entity(stamp_ns, "palm", entity_id, arrows=arrows, frame_locked=False)


def scene(entities: Sequence[SceneEntity]) -> SceneUpdate:
    return SceneUpdate(entities=list(entities))


# ------------------------------------------------------------------------------------- camera
def project(info: CameraInfo, p_P: ArrayLike) -> F64:
    """Pixels (k, 2) of the points ``p_P`` (n, 3, m, in P) in front of the camera (z_C > 1 mm),
    through ``X_PC``, ``K`` and the plumb-bob distortion ``(k1, k2, p1, p2, k3)`` (longer
    distortion vectors: their first five terms)."""
    X_CP = fr.inverse(info.X_PC.matrix())
    p_C = fr.transform_points(X_CP, np.asarray(p_P, dtype=float).reshape(-1, 3))
    p_C = p_C[p_C[:, 2] > 1e-3]
    x, y = p_C[:, 0] / p_C[:, 2], p_C[:, 1] / p_C[:, 2]
    d = (list(info.distortion) + [0.0] * 5)[:5]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    K = np.asarray(info.K, dtype=float).reshape(3, 3)
    return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])


def outline_px(info: CameraInfo, obj: ObjectModel, X_PO: ArrayLike) -> F64:
    """The convex outline (k, 2) px of the object at ``X_PO`` (4, 4) as the camera sees it (the
    hull of its projected mesh vertices); empty (0, 2) when it is behind the camera."""
    uv = project(info, fr.transform_points(X_PO, obj.mesh_vertices))
    if len(uv) < 3:
        return np.zeros((0, 2))
    try:
        hull = ConvexHull(uv)
    except QhullError:
        return np.zeros((0, 2))
    return np.asarray(uv[hull.vertices])


@dataclass(frozen=True)
class Outline:
    """A closed polygon (k, 2) px to draw on an image, its colour and label."""

    label: str
    points_px: F64
    rgba: RGBA


def image_annotations(stamp_ns: int, outlines: Sequence[Outline],
                tags: Sequence[TagDetection]) -> ImageAnnotations:
    """Image overlays at the image's stamp: each outline as a line loop with its label, each
    AprilTag as its corner loop (libapriltag's corner order) with its id."""
    ts = timestamp(stamp_ns)
    points: list[PointsAnnotation] = []
    texts: list[TextAnnotation] = []
    for o in outlines:
        if len(o.points_px) < 3:
            continue
        points.append(PointsAnnotation(
            timestamp=ts, type=PointsAnnotationType.LineLoop, thickness=2.0,
            points=[Point2(x=u, y=v) for u, v in o.points_px.tolist()],
            outline_color=color(o.rgba)))
        u, v = o.points_px[np.argmin(o.points_px[:, 1])].tolist()
        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=u, y=v - 4.0), text=o.label,
                                    font_size=14.0, text_color=color(o.rgba),
                                    background_color=color((0.0, 0.0, 0.0, 0.5))))
    for t in tags:
        points.append(PointsAnnotation(
            timestamp=ts, type=PointsAnnotationType.LineLoop, thickness=2.0,
            points=[Point2(x=u, y=v) for u, v in t.corners_px.tolist()],
            outline_color=color(TAG_RGBA)))
        u, v = t.center_px.tolist()
        texts.append(TextAnnotation(timestamp=ts, position=Point2(x=u, y=v), text=f"tag {t.tag_id}",
                                    font_size=12.0, text_color=color(TAG_RGBA)))
    return ImageAnnotations(timestamp=ts, points=points, texts=texts)


def feature_points(stamp_ns: int, uv_px: ArrayLike, rgba: Sequence[float]) -> ImageAnnotations:
    """Image features ``uv_px`` (n, 2) px as one points annotation at the image's stamp."""
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    ts = timestamp(stamp_ns)
    points = [PointsAnnotation(
        timestamp=ts, type=PointsAnnotationType.Points, thickness=4.0,
        points=[Point2(x=u, y=v) for u, v in uv.tolist()], outline_color=color(rgba))] if len(
        uv) else []
    return ImageAnnotations(timestamp=ts, points=points)
