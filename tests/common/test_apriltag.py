"""The libapriltag binding: struct layout, corner positions and order, input handling, memory, and
detections on real simulator frames (``recordings/ketchup.mcap``) against the true pose.

Synthetic tags are libapriltag's own renderings (:func:`tag_image`, the official images) or
``cv2.aruco`` markers, pasted into a larger grey image and optionally warped by a known
homography; the expected corners are where the tag's black border square lands, in OpenCV pixel
coordinates (pixel centres at integers, so the square over pixel columns ``a..b-1`` has its edges
at ``a - 0.5`` and ``b - 0.5``).
"""

from __future__ import annotations

import ctypes
import gc
import platform
from pathlib import Path

import cv2
import numpy as np
import pytest

from graspstate.common import frames
from graspstate.common.messages import CameraInfo, GroundTruth, Image, RunTruth
from graspstate.common.models.objects import ObjectModel
from graspstate.common.recording import RecordingReader
from graspstate.common.vision import _libapriltag as capi
from graspstate.common.vision.apriltag import (
    DEBIAN_PACKAGE,
    AprilTagDetector,
    AprilTagLibraryError,
    TagDetection,
    load_library,
    tag_image,
    tag_pose_pnp,
)

REPO = Path(__file__).resolve().parents[2]
ARUCO_36H11 = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
IDEAL = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])  # libapriltag's order


@pytest.fixture(scope="module")
def detector():
    with AprilTagDetector() as d:
        yield d


def paste(canvas: np.ndarray, tag: np.ndarray, col: int, row: int) -> np.ndarray:
    """Paste ``tag`` (with its one-cell quiet zone, 10 cells) with its top-left pixel at
    (col, row); return the corners (4, 2) of its black square in libapriltag's order for the
    tag drawn upright: bottom-left, bottom-right, top-right, top-left (OpenCV pixels)."""
    canvas[row:row + tag.shape[0], col:col + tag.shape[1]] = tag
    cell = tag.shape[0] // 10
    lo_u, hi_u = col + cell - 0.5, col + 9 * cell - 0.5
    lo_v, hi_v = row + cell - 0.5, row + 9 * cell - 0.5
    return np.array([[lo_u, hi_v], [hi_u, hi_v], [hi_u, lo_v], [lo_u, lo_v]])


def aruco_tag(tag_id: int, px_per_cell: int) -> np.ndarray:
    """OpenCV's tag36h11 marker with a one-cell white quiet zone, (10 k, 10 k)."""
    marker = cv2.aruco.generateImageMarker(ARUCO_36H11, tag_id, 8 * px_per_cell, borderBits=1)
    return cv2.copyMakeBorder(marker, px_per_cell, px_per_cell, px_per_cell, px_per_cell,
                              cv2.BORDER_CONSTANT, value=255)


def quarter_turns(image: np.ndarray, of: np.ndarray) -> int:
    """k with ``np.rot90(of, k) == image`` (a tag drawn turned k quarter turns, counter-clockwise
    as displayed). Its detected corner i is then where the upright tag's corner (i + k) % 4 is."""
    for k in range(4):
        if np.array_equal(np.rot90(of, k), image):
            return k
    raise AssertionError("the images are not rotations of each other")


def homogeneous(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.c_[uv, np.ones(len(uv))] @ H.T
    return p[:, :2] / p[:, 2:]


# ---------------------------------------------------------------------------------------------
# The C structs
# ---------------------------------------------------------------------------------------------

@pytest.mark.skipif(platform.machine() != "x86_64", reason="offsets measured on x86-64")
def test_struct_layout_matches_the_c_headers() -> None:
    # sizeof/offsetof compiled against /usr/include/apriltag (libapriltag-dev 3.3.0-1+b1).
    expect = {
        capi.Detection: (112, {"family": 0, "id": 8, "hamming": 12, "decision_margin": 16,
                               "H": 24, "c": 32, "p": 48}),
        capi.Detector: (136, {"nthreads": 0, "quad_decimate": 4, "quad_sigma": 8,
                              "refine_edges": 12, "decode_sharpening": 16, "debug": 24,
                              "qtp": 28, "tp": 56, "nquads": 72, "tag_families": 80, "wp": 88,
                              "mutex": 96}),
        capi.QuadThreshParams: (28, {"cos_critical_rad": 12, "deglitch": 24}),
        capi.Family: (72, {"ncodes": 0, "codes": 8, "reversed_border": 24, "nbits": 28,
                           "h": 48, "name": 56, "impl": 64}),
        capi.ImageU8: (24, {"stride": 8, "buf": 16}),
        capi.ZArray: (24, {"size": 8, "data": 16}),
        capi.Matd: (8, {"data": 8}),
    }
    for struct, (size, offsets) in expect.items():
        assert ctypes.sizeof(struct) == size, struct.__name__
        assert {f: getattr(struct, f).offset for f in offsets} == offsets, struct.__name__


def test_layout_check_reads_the_library_defaults_and_catches_a_mismatch() -> None:
    lib = load_library()
    create, destroy = capi.family_functions(lib, "tag36h11")
    td, fam = lib.apriltag_detector_create(), create()
    try:
        capi.check_layout(td, fam, "tag36h11")  # as created: passes
        td.contents.qtp.max_nmaxima = 11  # what a shifted field would read
        with pytest.raises(AprilTagLibraryError, match=r"qtp\.max_nmaxima"):
            capi.check_layout(td, fam, "tag36h11")
        td.contents.qtp.max_nmaxima = 10
        with pytest.raises(AprilTagLibraryError, match=r"family\.name"):
            capi.check_layout(td, fam, "tag36h10")
    finally:
        capi.free(lib, td, fam, destroy)


def test_missing_library_names_the_debian_package() -> None:
    with pytest.raises(ImportError, match=DEBIAN_PACKAGE) as info:
        load_library("libapriltag_not_installed.so.3")
    assert isinstance(info.value, AprilTagLibraryError)


# ---------------------------------------------------------------------------------------------
# Synthetic images: positions, order, homography
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("turns", [0, 1, 2, 3])
def test_corners_are_in_libapriltags_order(detector: AprilTagDetector, turns: int) -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    upright = paste(canvas, np.rot90(tag_image(5, px_per_cell=12), turns), 200, 100)
    dets = detector.detect(canvas)
    assert [d.tag_id for d in dets] == [5]
    d = dets[0]
    assert d.family == "tag36h11" and d.hamming == 0 and d.decision_margin > 100.0
    # Upright, corner 0 is the tag's bottom-left; turned, the same tag corner moves along.
    np.testing.assert_allclose(d.corners_px, np.roll(upright, -turns, axis=0), atol=0.3)
    np.testing.assert_allclose(d.center_px, upright.mean(axis=0), atol=0.3)
    np.testing.assert_allclose(homogeneous(d.homography, IDEAL), d.corners_px, atol=1e-6)
    np.testing.assert_allclose(homogeneous(d.homography, np.zeros((1, 2)))[0], d.center_px,
                               atol=1e-6)
    # Counter-clockwise as displayed (y down): negative shoelace area.
    x, y = d.corners_px.T
    assert np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) < 0.0


@pytest.mark.parametrize("warp", ["rotate30", "perspective", "shrink"])
def test_warped_tag_corners_follow_the_homography(detector: AprilTagDetector, warp: str) -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    upright = paste(canvas, tag_image(42, px_per_cell=14), 250, 170)
    W = {
        "rotate30": np.vstack([cv2.getRotationMatrix2D((320.0, 240.0), 30.0, 1.0), [0, 0, 1]]),
        "perspective": cv2.getPerspectiveTransform(
            np.array([[0, 0], [640, 0], [640, 480], [0, 480]], np.float32),
            np.array([[40, 30], [600, 0], [560, 470], [70, 440]], np.float32)),
        "shrink": np.array([[0.45, 0.08, 60.0], [-0.05, 0.4, 90.0], [0.0, 0.0, 1.0]]),
    }[warp]
    warped = cv2.warpPerspective(canvas, W, (640, 480), flags=cv2.INTER_LINEAR,
                                 borderValue=255)
    dets = detector.detect(warped)
    assert [d.tag_id for d in dets] == [42]
    err = np.linalg.norm(dets[0].corners_px - homogeneous(W, upright), axis=1)
    assert err.max() < 1.0, err


def test_opencv_marker_is_found_with_its_corners(detector: AprilTagDetector) -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    marker = aruco_tag(17, 10)
    upright = paste(canvas, marker, 300, 200)
    (d,) = detector.detect(canvas)
    assert d.tag_id == 17
    # OpenCV draws the same tag, turned (180 deg in OpenCV 5.1): the order turns with it.
    turns = quarter_turns(marker[::10, ::10], tag_image(17))
    np.testing.assert_allclose(d.corners_px, np.roll(upright, -turns, axis=0), atol=0.3)


def test_several_tags_in_one_image_and_none_in_blank_ones(detector: AprilTagDetector) -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    placed = {0: (tag_image(0, px_per_cell=6), 10, 10), 3: (tag_image(3, px_per_cell=9), 120, 40),
              100: (aruco_tag(100, 8), 330, 20), 586: (tag_image(586, px_per_cell=12), 480, 300),
              250: (tag_image(250, px_per_cell=4), 40, 400)}
    expected = {i: paste(canvas, t, c, r) for i, (t, c, r) in placed.items()}
    dets = detector.detect(canvas)
    assert [d.tag_id for d in dets] == sorted(placed)
    for d in dets:
        err = np.linalg.norm(d.corners_px[:, None] - expected[d.tag_id][None], axis=2)
        assert err.min(axis=1).max() < 1.0, (d.tag_id, err)
    rng = np.random.default_rng(3)
    smooth = np.tile(np.linspace(0, 255, 640).astype(np.uint8), (480, 1))
    for blank in (np.zeros((480, 640), np.uint8), np.full((480, 640), 255, np.uint8), smooth,
                  rng.integers(0, 256, (480, 640), dtype=np.uint8)):
        assert detector.detect(blank) == []


def test_options_give_the_same_tags() -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    upright = paste(canvas, tag_image(9, px_per_cell=12), 150, 150)
    paste(canvas, tag_image(11, px_per_cell=12), 400, 200)
    before = canvas.copy()
    for kwargs in ({"quad_decimate": 2.0}, {"nthreads": 2}, {"quad_sigma": 0.8},
                   {"refine_edges": False, "decode_sharpening": 0.0, "max_hamming": 0}):
        with AprilTagDetector(**kwargs) as d:
            dets = d.detect(canvas)
        assert [t.tag_id for t in dets] == [9, 11], kwargs
        np.testing.assert_allclose(dets[0].corners_px, upright, atol=1.0, err_msg=str(kwargs))
    np.testing.assert_array_equal(canvas, before)  # quad_sigma blurs a copy, not the input


# ---------------------------------------------------------------------------------------------
# Inputs, lifetime, memory
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [
    np.zeros((48, 64, 3), np.uint8), np.zeros(64, np.uint8), np.zeros((48, 64), np.float32),
    np.zeros((48, 64), np.int16), np.zeros((0, 64), np.uint8), [[0, 255], [255, 0]],
])
def test_bad_images_raise_value_error_naming_the_argument(detector: AprilTagDetector,
                                                          bad: object) -> None:
    with pytest.raises(ValueError, match="`gray`"):
        detector.detect(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs", [{"family": "tag99h1"}, {"quad_decimate": 0.5},
                                    {"nthreads": 0}, {"quad_sigma": float("nan")},
                                    {"decode_sharpening": -1.0}, {"max_hamming": 3}])
def test_bad_options_raise_value_error_naming_the_argument(kwargs: dict) -> None:
    with pytest.raises(ValueError, match=f"`{next(iter(kwargs))}`"):
        AprilTagDetector(**kwargs)


def test_non_contiguous_and_tiny_images(detector: AprilTagDetector) -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    upright = paste(canvas, tag_image(21, px_per_cell=10), 100, 100)
    strided = np.repeat(canvas, 2, axis=1)[:, ::2]  # a view of the same picture, 2-byte steps
    for same in (strided, np.asfortranarray(canvas)):
        assert not same.flags.c_contiguous
        (d,) = detector.detect(same)
        assert d.tag_id == 21
        np.testing.assert_allclose(d.corners_px, upright, atol=0.3)
    # libapriltag 3.3.0 segfaults on images under 3 rows: tiny images have no tags instead.
    for shape in [(1, 1), (2, 640), (480, 2), (15, 15)]:
        assert detector.detect(np.zeros(shape, np.uint8)) == []


def test_close_twice_and_use_after_close() -> None:
    d = AprilTagDetector()
    assert not d.closed
    d.close()
    d.close()
    assert d.closed
    with pytest.raises(RuntimeError, match="closed"):
        d.detect(np.zeros((64, 64), np.uint8))
    with AprilTagDetector() as d2:
        pass
    assert d2.closed


def _rss_mb() -> float:
    return int(Path("/proc/self/statm").read_text().split()[1]) * 4096 / 1e6


def test_reuse_and_garbage_collection_do_not_leak() -> None:
    canvas = np.full((480, 640), 255, np.uint8)
    paste(canvas, tag_image(1, px_per_cell=10), 200, 150)
    rng = np.random.default_rng(0)
    with AprilTagDetector() as d:
        for _ in range(10):  # warm up: worker pool, allocator arenas
            d.detect(canvas)
        before = _rss_mb()
        for _ in range(100):
            noisy = np.clip(canvas + rng.normal(0, 8, canvas.shape), 0, 255).astype(np.uint8)
            assert [t.tag_id for t in d.detect(noisy)] == [1]
        assert _rss_mb() - before < 5.0
    # Each detector holds a ~36 MB decode table: twenty unfreed ones would show.
    before = _rss_mb()
    for _ in range(20):
        AprilTagDetector().detect(canvas)  # dropped at once: freed by its finalizer
    gc.collect()
    assert _rss_mb() - before < 30.0


def test_tag_image_is_the_libapriltag_tag() -> None:
    img = tag_image(7, px_per_cell=3)
    assert img.shape == (30, 30) and img.dtype == np.uint8
    assert np.all(img[:3] == 255) and np.all(img[3:6, 3:27] == 0)  # quiet zone, black border
    assert not np.array_equal(tag_image(7), tag_image(8))
    for bad in (-1, 587, 1.0):
        with pytest.raises(ValueError, match="`tag_id`"):
            tag_image(bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# PnP
# ---------------------------------------------------------------------------------------------

K_TEST = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])


def test_pnp_recovers_an_exact_pose() -> None:
    obj = ObjectModel.load("ketchup")
    tag = obj.tags[0]
    X_CT = frames.pose(frames.so3_exp([0.3, -0.4, 0.2]), [0.02, -0.01, 0.35])
    X_CO = X_CT @ frames.inverse(tag.X_OT)
    p_C = frames.transform_points(X_CO, tag.corners_O)
    uv = (p_C @ K_TEST.T)[:, :2] / p_C[:, 2:]
    det = TagDetection("tag36h11", tag.tag_id, 0, 200.0, uv.mean(axis=0), uv, np.eye(3))
    X = tag_pose_pnp(det, tag.corners_O, K_TEST)
    dp, dth = frames.pose_error(X, X_CO)
    assert np.linalg.norm(dp) < 1e-6 and np.linalg.norm(dth) < 1e-6
    with pytest.raises(ValueError, match="square"):
        tag_pose_pnp(det, tag.corners_O[[0, 2, 1, 3]], K_TEST)
    with pytest.raises(ValueError, match="`K`"):
        tag_pose_pnp(det, tag.corners_O, np.eye(2))


# ---------------------------------------------------------------------------------------------
# Real simulator frames
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ketchup_frames() -> tuple[list[tuple[np.ndarray, CameraInfo, GroundTruth]], RunTruth]:
    """(grey image, camera info, ground truth at the nearest stamp) of 50 ketchup frames, and the
    run's truth (where the simulated tags and the camera really are)."""
    path = REPO / "recordings" / "ketchup.mcap"
    if not path.exists():
        pytest.fail(f"{path} is missing: run `make recordings`")
    images, infos, truth = [], {}, []
    with RecordingReader(path) as reader:
        for m in reader.messages(keys=["camera/image", "camera/info", "ground_truth", "run"]):
            if isinstance(m.message, RunTruth):
                run = m.message
            elif isinstance(m.message, Image):
                images.append(m.message)
            elif isinstance(m.message, CameraInfo):
                infos[m.message.stamp_ns] = m.message
            elif isinstance(m.message, GroundTruth):
                truth.append(m.message)
    stamps = np.array([g.stamp_ns for g in truth])
    out: list[tuple[np.ndarray, CameraInfo, GroundTruth]] = []
    for img in images[::4]:
        gt = truth[int(np.argmin(np.abs(stamps - img.stamp_ns)))]
        grey = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        assert grey is not None
        out.append((grey, infos[img.stamp_ns], gt))
    assert len(out) >= 45 and out[0][0].shape == (480, 640)
    return out, run


def test_sim_frames_corners_and_pnp_match_the_true_pose(
        detector: AprilTagDetector, ketchup_frames: tuple[list, RunTruth]) -> None:
    # Against the simulated world, not the models: the true camera pose (CameraInfo carries the
    # calibrated one) and the simulated tags (the object differs from its model, realism paper).
    images, run = ketchup_frames
    model_tags = ObjectModel.load("ketchup").tags
    tags = {t.tag_id: t for t in model_tags}
    true_X_OT = {t.tag_id: X.matrix() for t, X in zip(model_tags, run.tag_X_OT, strict=True)}
    X_err_inv = frames.inverse(run.camera_pose_error.matrix())
    corner_err, pos_err_mm, rot_err_deg = [], [], []
    for grey, info, gt in images:
        X_CO = frames.inverse(info.X_PC.matrix() @ X_err_inv) @ gt.X_PO.matrix()
        K = np.array(info.K).reshape(3, 3)
        for d in detector.detect(grey):
            assert d.tag_id in tags and d.hamming == 0
            # The detection order is the printed tag's, and so is the model's corners_O; the
            # simulated tag sits at true_X_OT instead of the model's X_OT.
            tag = tags[d.tag_id]
            corners_T = frames.transform_points(frames.inverse(tag.X_OT), tag.corners_O)
            corners_O = frames.transform_points(true_X_OT[d.tag_id], corners_T)
            p_C = frames.transform_points(X_CO, corners_O)
            uv = (p_C @ K.T)[:, :2] / p_C[:, 2:]
            corner_err.append(np.median(np.linalg.norm(d.corners_px - uv, axis=1)))
            dp, dth = frames.pose_error(tag_pose_pnp(d, corners_O, K), X_CO)
            pos_err_mm.append(np.linalg.norm(dp) * 1e3)
            rot_err_deg.append(np.degrees(np.linalg.norm(dth)))
    assert len(corner_err) >= 5, "the ketchup tag should be seen in several frames"
    assert np.median(corner_err) <= 2.0 and max(corner_err) <= 3.0, corner_err
    assert np.median(pos_err_mm) <= 3.0 and max(pos_err_mm) <= 8.0, pos_err_mm
    assert np.median(rot_err_deg) <= 1.5 and max(rot_err_deg) <= 4.0, rot_err_deg
    print(f"\nketchup: {len(corner_err)} detections, corner error median "
          f"{np.median(corner_err):.2f} px max {max(corner_err):.2f} px; PnP median "
          f"{np.median(pos_err_mm):.2f} mm / {np.median(rot_err_deg):.2f} deg, max "
          f"{max(pos_err_mm):.2f} mm / {max(rot_err_deg):.2f} deg")
