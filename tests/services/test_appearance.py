"""Camera-side realism (object print, table texture, distractor): real scenes, real renders.

Scenes are built by :func:`graspstate.services.sim.scene.build_scene` itself, with
:func:`add_appearance` inserted where the lead calls it (after the environment, before the
compile); per-pixel geom ids come from MuJoCo's segmentation render of the same camera.
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any
from unittest import mock

import cv2
import mujoco
import numpy as np
import pytest

from graspstate.common import frames
from graspstate.common.models.hand import DEFAULT_HAND_URDF
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision import apriltag
from graspstate.services.sim import scenarios
from graspstate.services.sim import scene as scene_mod
from graspstate.services.sim.appearance import WORKSPACE_W, AppearanceConfig, add_appearance
from graspstate.services.sim.render import CameraRenderer

pytestmark = pytest.mark.slow

ALL = AppearanceConfig()
NONE = AppearanceConfig(object_print=False, table_texture=False, distractor=False)
PRINT = AppearanceConfig(object_print=True, table_texture=False, distractor=False)
TABLE = AppearanceConfig(object_print=False, table_texture=True, distractor=False)
NO_DISTRACTOR = AppearanceConfig(object_print=True, table_texture=True, distractor=False)


@lru_cache(maxsize=16)
def build(name: str, seed: int,
          config: AppearanceConfig) -> tuple[scene_mod.Scene, dict[str, Any]]:
    """The scenario's start scene with ``add_appearance(rng=default_rng(seed), config)``."""
    spec = scenarios.get(name).scene_spec(DEFAULT_HAND_URDF)
    truth: dict[str, Any] = {}
    original = scene_mod._add_environment

    def environment_then_appearance(mj: mujoco.MjSpec, s: scene_mod.SceneSpec) -> None:
        original(mj, s)
        truth.update(add_appearance(mj, ObjectModel.load(s.object_name), s.X_WO, s.camera,
                                    np.random.default_rng(seed), config))

    with mock.patch.object(scene_mod, "_add_environment", environment_then_appearance):
        built = scene_mod.build_scene(spec)
    return built, truth


def _posed(scene: scene_mod.Scene, yaw_deg: float) -> mujoco.MjData:
    """The start state, the object turned by ``yaw_deg`` about the world vertical."""
    data = mujoco.MjData(scene.model)
    scene.reset(data)
    adr = scene.object_qpos_adr
    R = frames.matrix_from_rpy([0.0, 0.0, np.radians(yaw_deg)]) @ scene.spec.X_WO[:3, :3]
    data.qpos[adr + 3:adr + 7] = frames.quat_wxyz_from_matrix(R)
    mujoco.mj_forward(scene.model, data)
    return data


@lru_cache(maxsize=32)
def rgb(name: str, seed: int, config: AppearanceConfig, yaw_deg: float = 0.0) -> np.ndarray:
    scene, _ = build(name, seed, config)
    cam = scene.spec.camera
    with CameraRenderer(scene.model, cam.width, cam.height) as r:
        out = r.render(_posed(scene, yaw_deg), scene.camera_id)
    out.flags.writeable = False
    return out


@lru_cache(maxsize=8)
def geom_ids(name: str, seed: int, config: AppearanceConfig) -> np.ndarray:
    """Per-pixel geom id (H, W) of the start scene (-1: none)."""
    scene, _ = build(name, seed, config)
    cam = scene.spec.camera
    r = mujoco.Renderer(scene.model, cam.height, cam.width)
    try:
        r.enable_segmentation_rendering()
        r.update_scene(_posed(scene, 0.0), camera=scene.camera_id)
        seg = r.render()
    finally:
        r.close()
    ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    ids.flags.writeable = False
    return ids


def _gid(scene: scene_mod.Scene, name: str) -> int:
    return mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, name)


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY).astype(float)


def test_truth_is_json_and_names_what_was_added() -> None:
    _, truth = build("ketchup", 1, ALL)
    again = json.loads(json.dumps(truth))
    assert again == truth
    assert set(truth) == {"seeds", "object_print", "table_texture", "distractor"}
    assert truth["object_print"]["parts"] == ["body", "cap"]  # not the tag patch
    _, water = build("water", 1, PRINT)
    assert set(water) == {"seeds", "object_print"}
    assert "body" not in water["object_print"]["parts"]  # the transparent body stays bare
    assert "label" in water["object_print"]["parts"]
    X = np.array(truth["distractor"]["X_W"])
    assert X.shape == (4, 4) and np.allclose(X[:3, :3].T @ X[:3, :3], np.eye(3))


def test_distractor_is_in_view_static_and_changes_its_pixels() -> None:
    scene, truth = build("ketchup", 1, ALL)
    d = truth["distractor"]
    g = _gid(scene, "distractor")
    assert g >= 0
    assert scene.model.geom_contype[g] == 0 and scene.model.geom_conaffinity[g] == 0
    assert scene.model.geom_bodyid[g] == 0  # static, in the world body
    # Where it projects (through the scene's own camera model) is where the renderer draws it.
    data = _posed(scene, 0.0)
    p_C = frames.transform_points(frames.inverse(scene.camera_pose(data)),
                                  np.array(d["X_W"])[None, :3, 3])
    u, v = (p_C @ scene.K.T)[0, :2] / p_C[0, 2]
    np.testing.assert_allclose([u, v], d["image_px"], atol=0.5)
    cam = scene.spec.camera
    assert 0 <= u < cam.width and 0 <= v < cam.height
    ids = geom_ids("ketchup", 1, ALL)
    mine = ids == g
    assert mine[round(v), round(u)] and mine.sum() > 500
    ys, xs = np.nonzero(mine)
    assert np.hypot(xs.mean() - u, ys.mean() - v) < 15.0
    # The same scene without it differs there (and the seed's table is the same: independent).
    diff = np.abs(_grey(rgb("ketchup", 1, ALL)) - _grey(rgb("ketchup", 1, NO_DISTRACTOR)))
    assert diff[mine].mean() > 15.0
    assert diff[~mine].mean() < 1.0  # its shadow aside, nothing else changed
    # Out of the hand's workspace.
    lo, hi = np.array(WORKSPACE_W[0]), np.array(WORKSPACE_W[1])
    c = np.array(d["X_W"])[:3, 3]
    assert not np.all((c[:2] > lo[:2]) & (c[:2] < hi[:2]))


@pytest.mark.parametrize("seed", range(12))
def test_distractor_placement_stays_out_of_the_workspace(seed: int) -> None:
    for name in ("ketchup", "pen"):  # the side and the down camera
        sc = scenarios.get(name)
        spec = mujoco.MjSpec()
        truth = add_appearance(spec, ObjectModel.load(sc.object_name), sc.X_WO, sc.camera,
                               np.random.default_rng(seed), AppearanceConfig(False, False, True))
        d: Any = truth["distractor"]
        c = np.array(d["X_W"])[:3, 3]
        size = np.array(d["size_m"])
        reach = 0.5 * np.hypot(size[0], size[1]) if d["shape"] == "box" else size[0]
        lo, hi = np.array(WORKSPACE_W[0]), np.array(WORKSPACE_W[1])
        gap = np.maximum(lo[:2] - c[:2], c[:2] - hi[:2]).max()  # > 0: outside in x or y
        assert gap > reach, f"{name} seed {seed}: {d}"
        assert abs(c[0]) + reach < scene_mod.TABLE_HALF_M[0]
        assert abs(c[1]) + reach < scene_mod.TABLE_HALF_M[1]
        height = size[2] if d["shape"] == "box" else size[1]
        assert c[2] == pytest.approx(0.5 * height)  # standing on the table top
        r = np.hypot(*(np.array(d["image_px"]) - [sc.camera.width / 2, sc.camera.height / 2]))
        assert 0.5 * np.hypot(sc.camera.width, sc.camera.height) * 0.55 < r


def test_table_texture_adds_moderate_contrast() -> None:
    scene, _ = build("ketchup", 1, NONE)
    table = geom_ids("ketchup", 1, NONE) == _gid(scene, "table")
    assert table.sum() > 50_000
    plain, textured = _grey(rgb("ketchup", 1, NONE))[table], _grey(rgb("ketchup", 1, TABLE))[table]
    # The plain table's spread is its lighting and the shadows; the texture adds to it.
    assert np.var(textured) > 1.3 * np.var(plain)
    assert np.std(textured - plain) > 5.0
    # Readable: a moderate spread still.
    assert np.std(textured) < 35.0 and abs(textured.mean() - plain.mean()) < 25.0


def test_print_changes_the_object_and_leaves_the_tags() -> None:
    scene, _ = build("ketchup", 1, NONE)
    ids = geom_ids("ketchup", 1, NONE)
    body = ids == _gid(scene, "object_body")
    tags = np.isin(ids, [_gid(scene, f"object_tag_{k}") for k in range(2)])
    assert body.sum() > 2000 and tags.sum() > 500
    a, b = rgb("ketchup", 1, NONE), rgb("ketchup", 1, PRINT)
    changed = np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 40
    assert changed[body].mean() > 0.15
    np.testing.assert_array_equal(a[tags], b[tags])  # the tags' pixels are untouched
    # Transparency of the water bottle's body is kept; its label is printed.
    water, _ = build("water", 1, PRINT)
    assert water.model.geom_rgba[_gid(water, "object_body"), 3] < 1.0
    assert water.model.geom_matid[_gid(water, "object_body")] == -1
    assert water.model.geom_matid[_gid(water, "object_label")] >= 0


@pytest.mark.parametrize("name", ["ketchup", "water", "brush"])
def test_tags_detected_as_without_print(name: str) -> None:
    found: dict[AppearanceConfig, dict[float, dict[int, np.ndarray]]] = {}
    with apriltag.AprilTagDetector() as detector:
        for config in (NONE, ALL):
            found[config] = {}
            for yaw in (-45.0, -15.0, 15.0):
                dets = detector.detect(_grey(rgb(name, 1, config, yaw)).astype(np.uint8))
                found[config][yaw] = {d.tag_id: d.corners_px for d in dets}
    assert sum(len(f) for f in found[NONE].values()) >= 3
    for yaw, plain in found[NONE].items():
        printed = found[ALL][yaw]
        assert set(printed) == set(plain), f"{name} at {yaw} deg: {plain} vs {printed}"
        for tag_id, corners in plain.items():
            assert np.abs(printed[tag_id] - corners).max() < 0.5


def test_same_seed_same_pixels_other_seed_other_pixels() -> None:
    first = rgb("water", 1, ALL)
    build.cache_clear()  # a fresh build from the same seed
    rgb.cache_clear()
    np.testing.assert_array_equal(rgb("water", 1, ALL), first)
    other = rgb("water", 2, ALL)
    assert np.abs(other.astype(int) - first.astype(int)).mean() > 2.0
