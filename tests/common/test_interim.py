"""Interim estimates (graspstate.common.estimation.interim): predicted exactly as the estimator
predicts, and without changing it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import find_key, load_models
from graspstate.common.messages import JointState, SceneInit
from graspstate.common.recording import RecordingReader

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "ketchup.mcap"


@pytest.fixture(scope="module")
def ketchup() -> tuple[SceneInit, list[JointState], object, object]:
    reader = RecordingReader(RECORDING)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", RECORDING))
    assert isinstance(scene, SceneInit)
    joints = [r.message for r in reader.messages(keys=[find_key(keys, "hand/joint_state",
                                                                RECORDING)])]
    hand, obj = load_models(scene)
    return scene, [j for j in joints if isinstance(j, JointState)][:1200], hand, obj


def test_interim_estimates_are_the_estimators_own_predictions(ketchup) -> None:
    """Between two fusion steps the extrapolator's estimates equal the estimator's predicted
    ones bit for bit; at a fusion step it gives the prediction the update then corrects."""
    scene, joints, hand, obj = ketchup
    f = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE)
    compared = fused_seen = 0
    for k, js in enumerate(joints):
        if k > 600 and not f.fusion_due(js.stamp_ns):
            ex = f.extrapolator()
            interim = ex.step(js)
            own = f.step(js)
            assert interim is not None and own is not None
            assert "interim" in interim.flags and "predicted" in interim.flags
            assert "interim" not in own.flags and "predicted" in own.flags
            assert interim.seq == own.seq - 1  # the seq of the estimate it extrapolates
            for field in ("X_PO", "pose_covariance", "bias_rad", "bias_std_rad", "health"):
                assert getattr(interim, field) == getattr(own, field), field
            compared += 1
            continue
        if k > 600 and f.fusion_due(js.stamp_ns):
            ex = f.extrapolator()
            interim = ex.step(js)
            own = f.step(js)
            assert interim is not None and own is not None and "predicted" not in own.flags
            assert interim.stamp_ns == own.stamp_ns
            fused_seen += 1
            continue
        f.step(js)
    assert compared > 300 and fused_seen > 10


def test_extrapolating_leaves_the_estimator_unchanged(ketchup) -> None:
    """Interim estimates for the joint states during every fusion step (as the fusion service
    makes them) leave the estimator's run bit for bit as without them."""
    scene, joints, hand, obj = ketchup
    plain = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, contact_messages=False)
    with_interim = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, contact_messages=False)
    made = 0
    for k, js in enumerate(joints):
        plain.step(js)
        if with_interim.fusion_due(js.stamp_ns):
            ex = with_interim.extrapolator()
            for later in joints[k:k + 4]:  # what arrives while the step's queries run
                made += ex.step(later) is not None
        with_interim.step(js)
    assert made > 100
    a, b = plain.state, with_interim.state
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.X_PO, b.X_PO)
    np.testing.assert_array_equal(a.P, b.P)
    assert plain.stats == with_interim.stats


def test_no_extrapolator_before_the_first_joint_state(ketchup) -> None:
    scene, joints, hand, obj = ketchup
    f = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE)
    assert not f.fusion_due(joints[0].stamp_ns)  # the first step fuses, but has no interim
    with pytest.raises(RuntimeError, match="no joint state"):
        f.extrapolator()
    f.step(joints[0])
    assert not f.fusion_due(joints[0].stamp_ns)  # a duplicate stamp is not a step
    rigid = GraspEKF(hand, obj, scene, Mode.RIGID)
    rigid.step(joints[0])
    assert not rigid.fusion_due(joints[-1].stamp_ns)
