"""The vision-pnp baseline (graspstate.common.vision.pnp): solvePnP per image, held between."""

from __future__ import annotations

import numpy as np

from graspstate.common import frames as fr
from graspstate.common.messages import FeatureSet
from graspstate.common.vision.pnp import solve_pnp
from tests.common.test_pixel_update import CAMERA, POINTS_O, X_TRUE


def test_exact_pixels_give_the_pose_back() -> None:
    uv, _ = CAMERA.project(X_TRUE, POINTS_O)
    X = solve_pnp(CAMERA, uv, POINTS_O)
    assert X is not None
    dp, dth = fr.pose_error(X_TRUE, X)
    assert dp < 1e-6 and dth < 1e-6


def test_too_few_points_give_none() -> None:
    uv, _ = CAMERA.project(X_TRUE, POINTS_O[:3])
    assert solve_pnp(CAMERA, uv, POINTS_O[:3]) is None


def test_baseline_holds_the_last_solution(tmp_path) -> None:
    from graspstate.common.grasp_synthesis import scene_init
    from graspstate.common.messages import JointState
    from graspstate.common.vision.pnp import PnpBaseline
    from tests.common.grasp_scenes import write_box_object, write_parallel_gripper

    urdf, box = write_parallel_gripper(tmp_path), write_box_object(tmp_path)
    names = ["left_slide", "right_slide"]
    b = PnpBaseline(scene_init(urdf, box, names, np.eye(4)), 2)
    js = [JointState(stamp_ns=k, names=names, q_rad=[0.02, 0.02]) for k in (1, 2, 3)]
    assert b.advance(js[0]) and b.state is not None
    assert np.allclose(b.state.X_PO, np.eye(4))  # the initial estimate before any image
    uv, _ = CAMERA.project(X_TRUE, POINTS_O)
    fs = FeatureSet(stamp_ns=1, source="apriltag", pixels_px=uv.ravel().tolist(),
                    points_O=POINTS_O.ravel().tolist())
    assert b.fuse_features(CAMERA, fs).status == "fused"
    assert b.advance(js[1]) and b.advance(js[2])  # held while no image comes
    assert fr.pose_error(X_TRUE, b.state.X_PO)[0] < 1e-6
    assert not b.advance(js[2])  # a repeated stamp is refused like the filter refuses it
