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
from graspstate.common.vision.render import SceneRenderer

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
    with SceneRenderer(brush["hand"], brush["obj"], brush["camera"].width,
                       brush["camera"].height) as renderer:
        cam, q, X_true = brush["camera"], brush["q"], brush["X_true"]
        away = X_true.copy()
        away[:3, 3] += [0.0, 0.0, 5.0]  # the object far out of view: the hand alone
        hand_only = renderer.render(cam, away, q).gray
        X0 = _offset(X_true, 0)
        found = extract_features(hand_only, renderer.render(cam, X0, q), cam, X0)
        # the real recorded frame without the object's pixels: the table shows there
        real = brush["image"].copy()
        view_true = renderer.render(cam, X_true, q)
        real[view_true.object_mask] = int(np.median(real[~view_true.object_mask]))
        found_real = extract_features(real, renderer.render(cam, X0, q), cam, X0)
    assert len(found) == 0 and len(found_real) == 0, (found.counts, found_real.counts)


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
