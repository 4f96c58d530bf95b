"""GraspEKF stepping on JointState messages (graspstate.common.estimation.estimator)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.grasp_synthesis import scene_init
from graspstate.common.messages import JointState, MessageError, decode
from graspstate.common.models.hand import HandModel
from graspstate.common.models.objects import ObjectModel
from tests.common.grasp_scenes import (
    BOX_HALF_M,
    write_box_object,
    write_parallel_gripper,
)

NAMES = ["left_slide", "right_slide"]
SQUEEZE = [-10.0, -10.0]  # N: both fingers push into the box (tau = J^T lambda)


@pytest.fixture(scope="module")
def gripper(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("gripper")
    urdf, box_dir = write_parallel_gripper(d), write_box_object(d)
    return HandModel.from_urdf(urdf), ObjectModel.load(box_dir), urdf, box_dir


def _filter(gripper, mode: Mode | str, offset=(0.0, 0.006, 0.0), **cfg) -> GraspEKF:
    hand, box, urdf, box_dir = gripper
    scene = scene_init(urdf, box_dir, NAMES, fr.pose(np.eye(3), offset), sigma_bias_rad=1e-4)
    return GraspEKF(hand, box, scene, mode, EkfConfig(**cfg))


def _js(stamp_ns: int, q=(BOX_HALF_M, BOX_HALF_M), tau=SQUEEZE, names=NAMES) -> JointState:
    return JointState(stamp_ns=stamp_ns, names=list(names), q_rad=list(q),
                      tau_Nm=None if tau is None else list(tau))


def test_rejects_duplicate_and_out_of_order_stamps(gripper) -> None:
    f = _filter(gripper, Mode.JOINTS, update_rate_hz=None)
    assert f.step(_js(1_000_000)) is not None
    est = f.step(_js(2_000_000))
    assert est is not None and est.stamp_ns == 2_000_000
    state = f.state
    # A duplicate and an older stamp, even with other joint values, change nothing.
    assert f.step(_js(2_000_000, q=(0.01, 0.03))) is None
    assert f.step(_js(1_500_000, q=(0.01, 0.03))) is None
    assert f.state is state
    assert (f.stats.duplicate, f.stats.out_of_order, f.stats.accepted) == (1, 1, 2)
    assert len(f.history) == 2
    nxt = f.step(_js(3_000_000))
    assert nxt is not None and nxt.seq == est.seq + 1


def test_nan_joint_state_is_rejected_by_the_messages_layer() -> None:
    with pytest.raises(ValueError, match="q_rad"):
        JointState(stamp_ns=1, names=NAMES, q_rad=[0.02, math.nan])
    raw = msgspec.msgpack.encode({"type": "JointState", "stamp_ns": 1, "names": NAMES,
                                  "q_rad": [0.02, math.nan]})
    with pytest.raises(MessageError, match="q_rad"):
        decode(JointState, raw)


def test_penetration_resolved_and_torque_contacts_used(gripper) -> None:
    """6 mm too far +y: the left finger is inside the estimate, the right one 6 mm away."""
    for mode in (Mode.JOINTS, Mode.JOINTS_TORQUE):
        f = _filter(gripper, mode, update_rate_hz=None)
        for k in range(1, 6):
            est = f.step(_js(k * 1_000_000))
        assert est is not None and est.mode == mode.value
        assert f.state is not None
        assert abs(f.state.X_PO[1, 3]) < 0.0005, mode
        links = {c.link: c for c in est.contacts}
        if mode is Mode.JOINTS_TORQUE:
            # both fingers: the right one through its torque (accepted although not touching)
            assert set(links) == {"left", "right"}
            assert all(c.force_N is not None for c in est.contacts)
            right_force = links["right"].force_N
            assert right_force is not None
            assert right_force[1] > 5.0  # pushes the box towards +y
        cov = np.array(est.pose_covariance).reshape(6, 6)
        # y pinned to about the contact noise (one contact, or two with the torque one)
        assert cov[1, 1] < (1.25 * f.config.sigma_contact_m) ** 2 and len(est.bias_rad) == 2


def test_torque_mode_without_torques_falls_back_to_kinematic_contacts(gripper) -> None:
    f = _filter(gripper, Mode.JOINTS_TORQUE, update_rate_hz=None)
    est = f.step(_js(1_000_000, tau=None))
    assert est is not None
    assert "no_torque" in est.flags and [c.link for c in est.contacts] == ["left"]


def test_rigid_keeps_the_initial_estimate(gripper) -> None:
    f = _filter(gripper, "rigid")
    for k in range(1, 20):
        est = f.step(_js(k * 1_000_000, q=(BOX_HALF_M + 0.001 * k, BOX_HALF_M - 0.001 * k)))
    assert est is not None
    assert est.X_PO.p_m == pytest.approx([0.0, 0.006, 0.0])
    assert est.contacts == [] and f.stats.fused == 19


def test_reserved_and_unknown_modes_raise_clear_errors(gripper) -> None:
    with pytest.raises(ValueError, match="baseline without a filter"):
        _filter(gripper, "vision-pnp")
    with pytest.raises(ValueError, match="unknown mode 'torque'"):
        Mode.parse("torque")


def test_steps_between_fusions_are_predicted_at_their_own_stamp(gripper) -> None:
    f = _filter(gripper, Mode.JOINTS, update_rate_hz=100.0)
    ests = [f.step(_js(k * 1_000_000)) for k in range(1, 32)]  # 1 kHz for 30 ms, still hand
    assert f.stats.fused == 4 and f.stats.predicted == 27  # fused at 1, 11, 21, 31 ms
    first, between, later = ests[0], ests[1], ests[10]
    assert first is not None and between is not None and later is not None
    assert between.flags == ["predicted"] and between.stamp_ns == 2_000_000
    assert later.flags == []
    # Nothing moves, so the pose stays; the covariance grows by the process noise until the
    # next fusion step shrinks it.
    assert between.X_PO.p_m == pytest.approx(first.X_PO.p_m, abs=1e-12)
    var = [np.trace(np.reshape(e.pose_covariance, (6, 6))[:3, :3]) for e in ests[:12] if e]
    assert np.all(np.diff(var[:10]) > 0.0)  # 1..10 ms: growing
    assert var[10] < var[9]  # fused at 11 ms


def test_predicted_steps_follow_moving_fingers(gripper) -> None:
    f = _filter(gripper, Mode.JOINTS, offset=(0.0, 0.0, 0.0), update_rate_hz=50.0)
    ys = []
    # Fingers 0.5 mm into the box, sliding +y at 0.1 m/s; joints at 1 kHz, fused at 50 Hz.
    for k in range(1, 41):
        s = 1e-4 * k
        est = f.step(_js(1_000_000 * k, q=(BOX_HALF_M - 5e-4 + s, BOX_HALF_M - 5e-4 - s)))
        assert est is not None
        ys.append(est.X_PO.p_m[1])
    # Between fusion steps too, the estimate moves with the fingers (not held back).
    steps = np.diff(ys[21:40])
    assert np.all(steps > 0.5e-4), steps


def test_moving_fingers_carry_the_estimate(gripper) -> None:
    """Both fingers slide +y by 5 mm in 0.1 s: one pushes the box, the estimate follows by the
    updates. In steady state it would lag by v sqrt(R_c / Q_c) = 50 mm/s * sqrt((2 mm)^2 0.2 s /
    (8 mm/s^0.5)^2) = 5.6 mm, whatever the fusion rate (here every joint state, 1 kHz); after
    0.1 s it has followed about half of the 5 mm (2.6 mm)."""
    f = _filter(gripper, Mode.JOINTS_TORQUE, offset=(0.0, 0.0, 0.0), update_rate_hz=None)
    for k in range(101):
        s = 0.005 * k / 100
        est = f.step(_js(1_000_000 * (k + 1), q=(BOX_HALF_M + s, BOX_HALF_M - s)))
    assert est is not None
    assert 0.0015 < est.X_PO.p_m[1] < 0.005 + 0.0015


def test_joint_order_by_name_and_unknown_names(gripper) -> None:
    a = _filter(gripper, Mode.JOINTS, update_rate_hz=None)
    b = _filter(gripper, Mode.JOINTS, update_rate_hz=None)
    q = (BOX_HALF_M + 0.002, BOX_HALF_M)
    ea = a.step(_js(1_000_000, q=q))
    eb = b.step(_js(1_000_000, q=q[::-1], tau=SQUEEZE[::-1], names=NAMES[::-1]))
    assert ea is not None and eb is not None
    assert ea.X_PO == eb.X_PO
    assert a.step(_js(2_000_000, names=["left_slide", "wrist"])) is None
    assert a.stats.bad_names == 1


def test_history_is_bounded_and_state_at_finds_snapshots(gripper) -> None:
    f = _filter(gripper, Mode.JOINTS, history_s=0.02, update_rate_hz=None)
    for k in range(1, 51):  # 50 ms at 1 kHz
        f.step(_js(k * 1_000_000))
    stamps = [e.inputs.stamp_ns for e in f.history]
    assert stamps == sorted(stamps) and stamps[-1] - stamps[0] <= 20_000_000
    assert len(stamps) == 21
    assert f.state_at(10_000_000) is None  # older than the history
    s = f.state_at(45_500_000)
    assert s is not None and s.stamp_ns == 45_000_000
    assert f.state_at(50_000_000) is f.state


def test_touch_distance_makes_near_links_kinematic_contacts(gripper) -> None:
    """Box 0.3 mm towards +y: the left finger is 0.3 mm deep, the right one 0.3 mm away."""
    links = {}
    for touch in (0.0, 0.001):
        f = _filter(gripper, Mode.JOINTS, offset=(0.0, 0.0003, 0.0), update_rate_hz=None,
                    touch_distance_m=touch)
        est = f.step(_js(1_000_000, tau=None))
        assert est is not None
        links[touch] = sorted(c.link for c in est.contacts)
    assert links == {0.0: ["left"], 0.001: ["left", "right"]}


def test_contact_depth_is_the_rest_penetration(gripper) -> None:
    """Only the left finger touches (the right one is 10 mm away), 2 mm deep at the start: the
    update stops at ``contact_depth_m`` deep instead of at d = 0."""
    far = (BOX_HALF_M, BOX_HALF_M + 0.01)
    ends = {}
    for depth in (0.0, 0.0005):
        f = _filter(gripper, Mode.JOINTS, offset=(0.0, 0.002, 0.0), update_rate_hz=None,
                    contact_depth_m=depth)
        for k in range(1, 30):
            est = f.step(_js(k * 1_000_000, q=far, tau=None))
        assert est is not None
        ends[depth] = est.X_PO.p_m[1]
    assert ends[0.0] == pytest.approx(0.0, abs=1e-4)
    assert ends[0.0005] == pytest.approx(0.0005, abs=1e-4)
