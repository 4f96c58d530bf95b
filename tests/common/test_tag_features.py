"""AprilTag features (graspstate.common.vision.tag_features) from images drawn by homography of
libapriltag's own tag image, seen by two cameras: both give the features of one pose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.messages import Image
from graspstate.common.models.objects import ObjectModel, TagDefinition
from graspstate.common.vision.apriltag import tag_image
from graspstate.common.vision.camera import PinholeCamera, look_at
from graspstate.common.vision.pnp import solve_pnp
from graspstate.common.vision.tag_features import TagFeatureExtractor

W, H = 640, 480
K = np.array([[560.0, 0.0, 319.5], [0.0, 560.0, 239.5], [0.0, 0.0, 1.0]])
PX_PER_CELL = 24




def _render(camera: PinholeCamera, X_PO: np.ndarray, tag: TagDefinition) -> Image:
    """The printed tag (quiet zone included) as ``camera`` sees it on the object at ``X_PO``."""
    src = tag_image(tag.tag_id, px_per_cell=PX_PER_CELL).astype(np.uint8)
    n = src.shape[0]
    edge = tag.size_m * 10 / 8  # the quiet zone's square
    # image corners (pixel edges) and the same points in T: x along columns, y down rows
    src_px = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]])
    pts_T = np.column_stack([(src_px + 0.5) / n * edge - edge / 2, np.zeros(4)])
    pts_O = pts_T @ tag.X_OT[:3, :3].T + tag.X_OT[:3, 3]
    dst_px, _ = camera.project(X_PO, pts_O)
    Hm = cv2.getPerspectiveTransform(src_px.astype(np.float32), dst_px.astype(np.float32))
    img = cv2.warpPerspective(src, Hm, (W, H), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=90)
    return Image(stamp_ns=1, width=W, height=H, encoding="mono8", data=img.tobytes())


@pytest.fixture(scope="module")
def ketchup() -> ObjectModel:
    return ObjectModel.load("ketchup")


def test_one_tag_two_cameras_consistent_features(ketchup: ObjectModel) -> None:
    tag = ketchup.tags[0]
    X_PO = fr.pose(fr.so3_exp([0.05, -0.1, 0.2]), [0.01, -0.02, 0.1])
    # the tag's outward normal (-z_T) in P, to place both cameras in front of it
    X_PT = X_PO @ tag.X_OT
    centre, out = X_PT[:3, 3], -X_PT[:3, 2]
    side = np.cross(out, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    cams = [PinholeCamera(name, K, look_at(centre + 0.25 * out + 0.08 * sign * side, centre),
                          W, H) for name, sign in (("left", -1.0), ("right", 1.0))]
    extractor = TagFeatureExtractor(ketchup)
    try:
        poses = []
        for cam in cams:
            found = extractor.features(_render(cam, X_PO, tag))
            assert list(found.tag_ids) == [tag.tag_id] * 4, cam.camera_id
            # the detected corners are where the model's corners project, in the right order
            expected, _ = cam.project(X_PO, found.points_O)
            assert np.abs(found.pixels_px - expected).max() < 0.75, cam.camera_id
            X = solve_pnp(cam, found.pixels_px, found.points_O)
            assert X is not None
            poses.append(X)
    finally:
        extractor.close()
    for X in poses:
        dp, dth = fr.pose_error(X_PO, X)
        assert dp < 2e-3 and np.degrees(dth) < 1.5
    dp, dth = fr.pose_error(poses[0], poses[1])
    assert dp < 3e-3 and np.degrees(dth) < 2.0


def test_image_without_the_object_gives_no_features(ketchup: ObjectModel) -> None:
    rng = np.random.default_rng(0)
    clutter = cv2.GaussianBlur(rng.integers(0, 256, (H, W), dtype=np.uint8), (5, 5), 0)
    extractor = TagFeatureExtractor(ketchup)
    try:
        found = extractor.features(Image(stamp_ns=1, width=W, height=H, encoding="mono8",
                                         data=clutter.tobytes()))
    finally:
        extractor.close()
    assert len(found) == 0
