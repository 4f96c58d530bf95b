"""Extracted features (graspstate.common.vision.contour_features) against the virtual view
(graspstate.common.vision.render): correction from a render with a known offset, nothing from
an image without the object, and no features from a see-through body."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.pixel_update import PixelUpdateConfig, pixel_update
from graspstate.common.evaluation import load_models
from graspstate.common.messages import CameraInfo, GroundTruth, Image, JointState
from graspstate.common.models.object_tags import closest_on_triangles
from graspstate.common.recording import RecordingReader, read_scene_init
from graspstate.common.vision.camera import PinholeCamera
from graspstate.common.vision.contour_features import extract_features
from graspstate.common.vision.pixels import image_pixels
from graspstate.common.vision.render import RenderedView, SceneRenderer

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"


def _frame(name: str, index: int) -> dict:
    """Models, camera, the image, the truth and the joints at the ``index``-th image of a
    shipped recording."""
    path = RECORDINGS / f"{name}.mcap"
    scene = read_scene_init(path)
    hand, obj = load_models(scene)
    info = gt = js = None
    n = 0
    with RecordingReader(path) as reader:
        for rec in reader.messages(keys=[c.key for c in reader.channels()]):
            m = rec.message
            if isinstance(m, CameraInfo):
                info = m
            elif isinstance(m, GroundTruth):
                gt = m
            elif isinstance(m, JointState):
                js = m
            elif isinstance(m, Image):
                n += 1
                if n > index:
                    image = m
                    break
    assert info is not None and gt is not None and js is not None
    return {"hand": hand, "obj": obj, "camera": PinholeCamera.from_info("main", info),
            "image": image_pixels(image, gray=True), "X_true": gt.X_PO.matrix(),
            "q": np.asarray(js.q_rad)}


@pytest.fixture(scope="module")
def brush() -> dict:
    return _frame("brush", 100)


def _offset(X: np.ndarray, seed: int) -> np.ndarray:
    """``X`` moved by 5 mm and turned by 3 deg, in directions drawn with ``seed``."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=6)
    d[:3] *= 0.005 / np.linalg.norm(d[:3])
    d[3:] *= np.radians(3.0) / np.linalg.norm(d[3:])
    return fr.retract(X, d)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_render_with_a_known_offset_loses_70_percent_of_it(brush: dict, seed: int) -> None:
    """The 'real' image: the scene rendered at the true pose. Three images of the still object
    are fused one after the other, each matched against a view rendered at the latest
    estimate (what the filter does with consecutive frames)."""
    with SceneRenderer(brush["hand"], brush["obj"], brush["camera"].width,
                       brush["camera"].height) as renderer:
        cam, q, X_true = brush["camera"], brush["q"], brush["X_true"]
        real = renderer.render(cam, X_true, q).gray
        X0 = _offset(X_true, seed)
        state = ekf.initial_state(0, X0, brush["hand"].nq, 0.01, np.radians(5.0), 1e-3)
        for _ in range(3):
            found = extract_features(real, renderer.render(cam, state.X_PO, q), cam,
                                     state.X_PO)
            assert len(found) >= 5
            state = pixel_update(state, cam, found.pixels_px, found.points_O,
                                 PixelUpdateConfig(sigma_px=2.0)).state
    (p0, r0), (p1, r1) = fr.pose_error(X_true, X0), fr.pose_error(X_true, state.X_PO)
    assert p1 < 0.3 * p0 and r1 < 0.3 * r0, (p1 * 1e3, np.degrees(r1))


@pytest.mark.slow
def test_no_object_in_the_image_no_features(brush: dict) -> None:
    import cv2

    with SceneRenderer(brush["hand"], brush["obj"], brush["camera"].width,
                       brush["camera"].height) as renderer:
        cam, q, X_true = brush["camera"], brush["q"], brush["X_true"]
        away = X_true.copy()
        away[:3, 3] += [0.0, 0.0, 5.0]  # the object far out of view: the hand alone
        hand_only = renderer.render(cam, away, q).gray
        X0 = _offset(X_true, 0)
        found = extract_features(hand_only, renderer.render(cam, X0, q), cam, X0)
        # the real recorded frame with the object's pixels inpainted from around them (a flat
        # fill would leave the object's outline in the image, which is what the pieces match)
        view_true = renderer.render(cam, X_true, q)
        region = _dilated(view_true.object_mask, 3) & ~view_true.hand_mask
        real = cv2.inpaint(brush["image"], region.astype(np.uint8) * 255, 5, cv2.INPAINT_TELEA)
        found_real = extract_features(real, renderer.render(cam, X0, q), cam, X0)
    assert len(found) == 0 and len(found_real) == 0, (found.counts, found_real.counts)


def _dilated(mask: np.ndarray, radius: int) -> np.ndarray:
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


@pytest.mark.slow
def test_see_through_body_gives_no_features() -> None:
    """Water: every feature extracted from a real frame lies on an opaque part (label, cap,
    tag patch), none on the transparent body alone."""
    water = _frame("water", 120)
    obj = water["obj"]
    opaque = [p for p in obj.parts if not p.transparent]
    assert any(p.transparent for p in obj.parts) and opaque
    tris = np.concatenate([p.vertices[p.faces] for p in opaque])
    with SceneRenderer(water["hand"], obj, water["camera"].width,
                       water["camera"].height) as renderer:
        X0 = _offset(water["X_true"], 1)
        found = extract_features(water["image"], renderer.render(water["camera"], X0,
                                                                  water["q"]),
                                 water["camera"], X0)
    assert len(found) >= 3, found.counts  # the label and the cap do give features
    for x in found.points_O:
        closest, _ = closest_on_triangles(x, tris)
        assert np.linalg.norm(closest - x) < 2e-3


def _rectangles(shape: tuple[int, int], rects: list[tuple[int, int, int, int]], level: int,
                background: int) -> np.ndarray:
    import cv2

    img = np.full(shape, background, dtype=np.uint8)
    for x0, y0, x1, y1 in rects:
        cv2.rectangle(img, (x0, y0), (x1, y1), level, thickness=-1)
    return img


_RECTS = [(80, 70, 140, 120), (180, 110, 240, 170)]  # two rectangles: eight corners
_H, _W = 240, 320


def _rectangle_scene(shift: tuple[int, int]) -> tuple[np.ndarray, RenderedView, PinholeCamera]:
    """The real image (the rectangles moved by ``shift`` px, on grey), the virtual view (them
    in place, on a plane 0.5 m away facing the camera) and its camera."""
    dx, dy = shift
    real = _rectangles((_H, _W), [(x0 + dx, y0 + dy, x1 + dx, y1 + dy)
                                  for x0, y0, x1, y1 in _RECTS], 170, 60)
    virtual = _rectangles((_H, _W), _RECTS, 180, 0)
    mask = virtual > 0
    view = RenderedView(virtual, np.where(mask, 0.5, np.inf), mask, np.zeros_like(mask))
    cam = PinholeCamera("test", np.array([[300.0, 0, _W / 2], [0, 300.0, _H / 2], [0, 0, 1]]),
                        np.eye(4), _W, _H)
    return real, view, cam


def test_pieces_placed_near_the_shared_translation() -> None:
    """Two rectangles (eight corners) seen shifted by (6, -4) px; one corner's vertex is worn
    away in the real image and a clean copy of it (a decoy) stands 10 px off. On its own that
    piece prefers the decoy and RANSAC then drops it; placed near the translation all pieces
    vote for, it is matched where it belongs, with the other seven."""
    import cv2

    from graspstate.common.vision.contour_features import ExtractedFeatures
    from graspstate.common.vision.feature_config import ContourFeatureConfig

    shift = np.array([6, -4])
    real, view, cam = _rectangle_scene((6, -4))
    worn = (140 + 6, 120 - 4)  # the first rectangle's bottom-right corner, in the real image
    cv2.circle(real, worn, 4, 60, thickness=-1)
    decoy = (worn[0] + 10, worn[1] + 10)
    cv2.rectangle(real, (decoy[0] - 12, decoy[1] - 12), decoy, 170, thickness=-1)
    alone = ContourFeatureConfig(min_chamfer_margin_px=0.01, vote_window_px=None)
    voted = ContourFeatureConfig(min_chamfer_margin_px=0.01, vote_window_px=5.0)
    found_alone = extract_features(real, view, cam, np.eye(4), alone)
    found_voted = extract_features(real, view, cam, np.eye(4), voted)

    def at_worn(found: ExtractedFeatures) -> bool:
        return bool(np.any(np.linalg.norm(found.virtual_px - (140, 120), axis=1) < 3))

    assert len(found_voted) == 8, found_voted.counts
    np.testing.assert_allclose(found_voted.pixels_px - found_voted.virtual_px,
                               np.tile(shift, (8, 1)), atol=1.5)
    assert at_worn(found_voted) and not at_worn(found_alone), (found_alone.counts,
                                                                found_alone.virtual_px)


def test_surface_slant_of_a_cylinder_and_a_tilted_plane() -> None:
    """``surface_slant`` from a depth map: ~1 where a cylinder faces the camera, near 0 at its
    occluding rim, cos 45 deg on a plane turned 45 deg about the image's vertical."""
    from graspstate.common.vision.contour_features import surface_slant

    h, w, f = 120, 160, 300.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    Kinv = np.linalg.inv(K)
    a = (np.arange(w) - w / 2) / f  # x_C / z_C of each column
    # cylinder of radius 3 cm, axis along the image's y, 0.5 m away: (a z)^2 + (z - 0.5)^2 = R^2
    A, B, C = a**2 + 1.0, -1.0, 0.25 - 0.03**2
    disc = B**2 - 4 * A * C
    z_col = np.where(disc >= 0, (-B - np.sqrt(np.maximum(disc, 0))) / (2 * A), np.inf)
    depth = np.tile(z_col, (h, 1))
    mask = np.isfinite(depth)
    cyl = RenderedView(np.zeros((h, w), np.uint8), depth, mask, np.zeros_like(mask))
    cols = np.flatnonzero(mask[0])

    def slant(view: RenderedView, u: int, v: int = h // 2) -> float:
        return surface_slant(view, Kinv, u, v, Kinv @ np.array([u, v, 1.0]))

    assert slant(cyl, w // 2) > 0.98
    assert slant(cyl, int(cols[-1])) < 0.35 and slant(cyl, int(cols[0])) < 0.35
    # a plane through (0, 0, 0.5) with normal (sin 45, 0, -cos 45): z = 0.5 / (1 - a)
    plane_z = np.tile(0.5 / (1.0 - a), (h, 1))
    plane = RenderedView(np.zeros((h, w), np.uint8), plane_z, np.ones((h, w), bool),
                         np.zeros((h, w), bool))
    u = w // 2
    ray = Kinv @ np.array([u, h // 2, 1.0])
    n = np.array([np.sin(np.pi / 4), 0.0, -np.cos(np.pi / 4)])
    assert slant(plane, u) == pytest.approx(abs(n @ ray) / np.linalg.norm(ray), abs=1e-6)


def test_rim_points_left_out_only_where_the_ray_grazes() -> None:
    """The rectangles of the test above lie on a plane facing the camera (slant 1): a threshold
    of 0.5 keeps every feature, one above 1 leaves every one out and counts it."""
    from graspstate.common.vision.feature_config import ContourFeatureConfig

    real, view, cam = _rectangle_scene((3, 2))
    kept = extract_features(real, view, cam, np.eye(4),
                            ContourFeatureConfig(min_surface_slant=0.5))
    dropped = extract_features(real, view, cam, np.eye(4),
                               ContourFeatureConfig(min_surface_slant=1.01))
    assert len(kept) == 8 and kept.counts["rim"] == 0, kept.counts
    assert len(dropped) == 0 and dropped.counts["rim"] == 8, dropped.counts


def test_rim_point_of_a_round_body_lies_where_the_ray_grazes_it() -> None:
    """The water bottle seen from the side: for rays along and just outside its outline, the
    rim point is on the ray (it projects back to the pixel) and beside the axis as seen from
    the camera (x_O within R^2 / D + 1 mm of 0), not on the surface facing the camera."""
    from graspstate.common.models.objects import ObjectModel
    from graspstate.common.vision.camera import look_at
    from graspstate.common.vision.contour_features import rim_point_O

    obj = ObjectModel.load("water")
    v = np.concatenate([p.vertices_O for p in obj.pieces])
    z_mid, radius = 0.5 * (v[:, 2].min() + v[:, 2].max()), float(np.abs(v[:, 1]).max())
    cam = PinholeCamera("side", np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]]),
                        look_at([0.5, 0.0, z_mid], [0.0, 0.0, z_mid]), 640, 480)
    u_outline = 320 + 600.0 * radius / 0.5  # about where the outline is in the image row
    for u in (u_outline - 1.0, u_outline, u_outline + 1.0):
        x_O = rim_point_O(obj, np.eye(4), cam, u, 240.0)
        uv, _ = cam.project(np.eye(4), x_O[None])
        np.testing.assert_allclose(uv[0], [u, 240.0], atol=1e-6)
        assert abs(x_O[0]) < radius**2 / 0.5 + 1e-3, x_O
