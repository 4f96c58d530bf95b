"""A second hand of another shape, shipped as data only (issue 12, item 4).

``tripod3`` (three fingers, nine joints; ``graspstate.common.models.hands``) grasps the water
bottle in a scenario defined as data (``scenarios/tripod3_water.yaml``). ``graspstate sim``
simulates it (6 s, realism ``paper``, no camera) and judges it a valid experiment, and
``graspstate eval``'s core estimates the pose from the recording, which names the hand: the
joint-based estimate ends closer to the truth than the rigid one. Nothing in the code names the
hand. About 15 s on two cores (marked slow).
"""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import cast

import mujoco
import numpy as np
import pytest
import yaml

from graspstate.cli import main as cli_main
from graspstate.common import frames
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import evaluate_recording, load_models
from graspstate.common.messages import GroundTruth, JointState, SceneInit
from graspstate.common.models import make_hand
from graspstate.common.models.hand import HandModel, shipped_hand_urdf
from graspstate.common.recording import RecordingReader
from graspstate.services.sim.core import SimConfig, Simulation
from graspstate.services.sim.experiment_checks import check_experiment, figures
from graspstate.services.sim.scenario_files import SCENARIOS_DIR, ScenarioFileError, load_scenario
from graspstate.services.sim.scenarios import SIDE_CAMERA
from graspstate.services.sim.scene import SceneSpec, build_scene, hand_spec

SCENARIO = SCENARIOS_DIR / "tripod3_water.yaml"
pytestmark = pytest.mark.slow  # ~15 s on two cores


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tripod3") / "tripod3_water.mcap"
    # Exit 0: the run is a valid experiment (held, touched by two links or more, lifted).
    assert cli_main(["sim", "--scenario", str(SCENARIO), "--no-camera", "--out", str(out)]) == 0
    return out


def _read(path: Path) -> tuple[SceneInit, list[JointState], list[GroundTruth]]:
    init: list[SceneInit] = []
    joints: list[JointState] = []
    truth: list[GroundTruth] = []
    with RecordingReader(path) as reader:
        for m in reader.messages():
            msg = m.message
            if isinstance(msg, SceneInit):
                init.append(msg)
            elif isinstance(msg, JointState):
                joints.append(msg)
            elif isinstance(msg, GroundTruth):
                truth.append(msg)
    return init[0], joints, truth


def test_sim_grasps_with_the_second_hand(recording: Path) -> None:
    init, joints, truth = _read(recording)
    urdf = shipped_hand_urdf("tripod3")
    assert urdf is not None
    hand = HandModel.from_urdf(urdf)
    assert init.hand_model == "tripod3.urdf" and init.object_model == "water"
    assert tuple(init.joint_names) == hand.joint_names == tuple(joints[0].names)
    assert len(joints[0].q_rad) == 9
    scenario = load_scenario(SCENARIO)
    assert check_experiment(scenario, truth, init.stamp_ns, hand) == []
    fig = figures(scenario, truth, init.stamp_ns, hand)
    assert fig["drift_mm"] < 5.0 and fig["touched_share"] > 0.99
    # Held by all three fingers and the palm from held_from_s on.
    held = [g for g in truth if (g.stamp_ns - init.stamp_ns) * 1e-9 >= scenario.held_from_s]
    touching = {k for g in held for k in g.contact_links}
    assert {"base_plate", "f1_distal", "f2_distal", "f3_distal"} <= touching
    share = np.mean([len({lk.split("_")[0] for lk in g.contact_links} - {"base"}) == 3
                     for g in held])
    assert share > 0.95, share


def test_eval_estimates_the_pose_with_the_second_hand(recording: Path) -> None:
    init, _, _ = _read(recording)
    hand, obj = load_models(init)  # by the name the recording gives it
    assert hand.name == "tripod3" and hand.nq == 9 and obj.name == "water"
    result = evaluate_recording(recording, (Mode.RIGID, Mode.JOINTS), models=(hand, obj))
    rigid, joints = result.results
    assert rigid.mode == "rigid" and joints.mode == "joints"
    # The initial estimate is 11.7 mm off (the scenario's init_offset); the bottle then slides
    # in the grasp: rigid ends ~20 mm off, the joint-based estimate within a few mm.
    assert joints.terminal_pos_err_mm < 0.5 * rigid.terminal_pos_err_mm, (rigid, joints)
    assert joints.terminal_pos_err_mm < 8.0 and joints.terminal_rot_err_deg < 5.0
    assert joints.rms_pos_err_mm < rigid.rms_pos_err_mm


def test_named_scenarios_reject_the_second_hand(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.mcap"
    assert cli_main(["sim", "water", "--hand", "tripod3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "hand tripod3 (tripod3.urdf) has no joint" in err and "scenario file" in err
    assert not out.exists()
    assert cli_main(["sim", "--scenario", str(SCENARIO), "--hand", "graspstate_hand",
                     "--out", str(out)]) == 2
    assert "has no joint 'f1_prox'" in capsys.readouterr().err
    assert cli_main(["sim", "water", "--scenario", str(SCENARIO), "--out", str(out)]) == 2
    assert "exactly one of SCENARIO" in capsys.readouterr().err
    assert cli_main(["sim", "--out", str(out)]) == 2


def test_named_scenario_with_another_object(tmp_path: Path) -> None:
    out = tmp_path / "water_ketchup.mcap"
    assert cli_main(["sim", "water", "--object", "ketchup", "--duration", "0.05", "--no-camera",
                     "--out", str(out)]) == 0
    init, _, _ = _read(out)
    assert init.object_model == "ketchup" and init.hand_model == "graspstate_hand.urdf"


# ----- any URDF builds in MuJoCo ---------------------------------------------------------------

def _ros_style_tripod(root: Path) -> Path:
    """tripod3 as a ROS package would ship it: ``root/tripod3/urdf/tripod3_ros.urdf`` with
    ``package://tripod3/meshes/...`` URIs, no ``<mujoco>`` element, a mount link without
    inertia or geometry as the root, and a fingertip pad on a fixed joint."""
    src = shipped_hand_urdf("tripod3")
    assert src is not None
    pkg = root / "tripod3"
    shutil.copytree(src.parent / "meshes", pkg / "meshes")
    tree = ET.parse(src)
    robot = tree.getroot()
    mj = robot.find("mujoco")
    assert mj is not None
    robot.remove(mj)
    for m in robot.iter("mesh"):
        m.set("filename", "package://tripod3/" + m.get("filename", ""))
    robot.insert(0, ET.fromstring('<link name="mount"/>'))
    robot.append(ET.fromstring(
        '<joint name="mount_fixed" type="fixed"><parent link="mount"/><child link="base_plate"/>'
        '<origin xyz="0 0 0" rpy="0 0 0"/></joint>'))
    robot.append(ET.fromstring(
        '<link name="f3_pad"><collision><origin xyz="0.02 0 0.008" rpy="0 0 0"/><geometry>'
        '<box size="0.01 0.012 0.002"/></geometry></collision></link>'))
    robot.append(ET.fromstring(
        '<joint name="f3_pad_fixed" type="fixed"><parent link="f3_distal"/>'
        '<child link="f3_pad"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>'))
    (pkg / "urdf").mkdir()
    path = pkg / "urdf" / "tripod3_ros.urdf"
    tree.write(path)
    return path


def test_a_ros_style_urdf_builds_and_grasps(tmp_path: Path) -> None:
    urdf = _ros_style_tripod(tmp_path)
    hand = HandModel.from_urdf(urdf)
    assert hand.root_link == "mount" and "f3_pad" in hand.leaf_links
    scene = build_scene(load_scenario(SCENARIO, hand).scene_spec(urdf), hand=hand)
    bodies = {scene.model.body(b).name for b in scene.hand_body_link}
    assert {lk.name for lk in hand.links} <= bodies  # every link its own body, by its name
    assert scene.model.body(scene.palm_body).name == "mount"
    sim = Simulation(load_scenario(SCENARIO, hand), SimConfig(
        duration_s=2.5, camera=False, realism="paper", hand_urdf=urdf))
    last = None
    for _, msg in sim.messages():
        if isinstance(msg, GroundTruth):
            last = msg
    assert last is not None and {"f1_distal", "f2_distal"} <= set(last.contact_links)


def test_the_test_gripper_builds(tmp_path: Path) -> None:
    """Continuous and prismatic joints, a scaled mesh, a fixed link (the estimator's test
    gripper): the scene compiles and its actuators follow the joints."""
    urdf = make_hand.write_gripper_urdf(tmp_path)
    hand = HandModel.from_urdf(urdf)
    X_WP = frames.pose(np.eye(3), [0.0, 0.0, 0.3])
    spec = SceneSpec(object_name="pen", X_WP=X_WP, X_WO=frames.pose(np.eye(3), [0.3, 0.0, 0.01]),
                     posture_init={}, camera=SIDE_CAMERA, hand_urdf=urdf)
    scene = build_scene(spec, hand=hand)
    assert len(scene.actuator_ids) == hand.nq == 3 and min(scene.actuator_ids) >= 0
    data = mujoco.MjData(scene.model)
    scene.reset(data)
    target = np.array([0.5, 0.005, 0.005])
    for _ in range(1500):
        scene.set_targets(data, target)
        mujoco.mj_step(scene.model, data)
    np.testing.assert_allclose(scene.joint_positions(data), target, atol=2e-3)


# ----- scenario files ------------------------------------------------------------------------

@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.update(colour="red"), "colour: unknown key"),
    (lambda d: d.pop("palm"), "palm: missing"),
    (lambda d: d.update(duration_s="long"), "duration_s: expected a number"),
    (lambda d: d["keyframes"][2].update(joints={"thumb_ip": 1.0}),
     "keyframes[2].joints.thumb_ip: hand tripod3 (tripod3.urdf) has no joint 'thumb_ip'"),
    (lambda d: d["keyframes"][1].update(joints={"f1_prox": 3.0}),
     "keyframes[1].joints.f1_prox: 3 is outside the joint's limits"),
    (lambda d: d["keyframes"][1].update(t_s=5.0), "keyframes[2].t_s: 2 s is before"),
    (lambda d: d.update(object="nosuch_object"), "object: object 'nosuch_object' not found"),
    (lambda d: d.update(hand="nosuch_hand"), "hand: hand 'nosuch_hand' is neither"),
    (lambda d: d["object_pose"].update(frame="table"), "object_pose.frame: 'table'"),
])
def test_scenario_file_errors_name_the_key(tmp_path: Path, edit: Callable[[dict], object],
                                           message: str) -> None:
    data = yaml.safe_load(SCENARIO.read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ScenarioFileError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and message in str(err.value), str(err.value)


def _two_link_urdf(path: Path, joint: str, collision: str) -> Path:
    path.write_text(f"""<robot name="two">
  <link name="base"><collision><geometry><box size="0.05 0.05 0.01"/></geometry></collision>
  </link>
  <link name="finger"><collision><geometry>{collision}</geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="finger"/>
    <origin xyz="0 0 0.05"/><axis xyz="1 0 0"/>{joint}</joint>
</robot>""")
    return path


def test_simulator_needs_an_effort_limit(tmp_path: Path) -> None:
    urdf = _two_link_urdf(tmp_path / "two.urdf",
                          '<limit lower="0" upper="1" effort="0" velocity="1"/>',
                          '<box size="0.02 0.02 0.02"/>')
    hand = HandModel.from_urdf(urdf)  # the estimator does not need it
    spec = SceneSpec(object_name="pen", X_WP=frames.pose(np.eye(3), [0.0, 0.0, 0.3]),
                     X_WO=frames.pose(np.eye(3), [0.3, 0.0, 0.01]), posture_init={},
                     camera=SIDE_CAMERA, hand_urdf=urdf)
    with pytest.raises(ValueError, match="joint 'j1' has effort limit 0"):
        build_scene(spec, hand=hand)


def test_simulator_names_a_collision_mesh_mujoco_cannot_read(tmp_path: Path) -> None:
    (tmp_path / "finger.dae").write_text("<COLLADA/>")
    urdf = _two_link_urdf(tmp_path / "two.urdf",
                          '<limit lower="0" upper="1" effort="1" velocity="1"/>',
                          '<mesh filename="finger.dae"/>')
    # Only the file name and mesh lookup of the hand are read (coal would need a real COLLADA).
    stub = cast(HandModel, SimpleNamespace(urdf_path=urdf,
                                           mesh_file=lambda name: tmp_path / name))
    with pytest.raises(ValueError, match=r"link 'finger': collision mesh 'finger\.dae' is a "
                                         r"\.dae file"):
        hand_spec(stub)
