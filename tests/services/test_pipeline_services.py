"""Each pipeline service as a real process on loopback, fed recorded messages over Zenoh, its
output compared with its in-process core (kinematics, torque, fusion, vision).

One router session (the test's) listens; every service connects to it. The processes are shared
by the tests of this module (starting them costs a few seconds each on two cores).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

import msgspec
import numpy as np
import pytest
import zenoh

from graspstate.common import messages, transport
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contacts import Keep
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.estimation.torque import infer_torque_contacts
from graspstate.common.evaluation import evaluate_recording, load_models
from graspstate.common.recording import RecordingReader
from graspstate.common.vision.recorded_features import tag_feature_sets
from graspstate.services.fusion.remote_contacts import RemoteContacts
from graspstate.services.kinematics.core import KinematicsAnswers, KinematicsCore
from graspstate.services.torque.core import TorqueAnswers, TorqueCore
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_for_service, wait_until

REPO = Path(__file__).resolve().parents[2]
KETCHUP = REPO / "recordings" / "ketchup.mcap"
NS = "graspstate"
M = TypeVar("M", bound=messages.Message)
NODES = {  # node id -> argv after `service`
    "kinematics": ["kinematics"],
    "torque": ["torque"],
    "fusion": ["fusion", "--estimator", "joints+torque", "--node", "fusion", "--interim"],
    "fusion-tag": ["fusion", "--estimator", "joints+torque+apriltag", "--node", "fusion-tag",
                   "--output-view", "fusion/tag/view", "--status-period", "0.3"],
    "vision": ["vision", "--sources", "apriltag"],
}


@dataclass
class Pipeline:
    router: zenoh.Session
    endpoint: str
    procs: dict[str, GraspstateProcess]
    log_dir: Path


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pipeline]:
    log_dir = tmp_path_factory.mktemp("pipeline")
    ep = endpoint(free_port())
    router = transport.open_session(transport.transport_args(listen=[ep], mode="router"))
    procs = {node: GraspstateProcess(["service", *argv, "--connect", ep], log_dir, node)
             for node, argv in NODES.items()}
    try:
        for node, proc in procs.items():
            wait_for_service(router, node, proc, timeout_s=60.0)
        yield Pipeline(router, ep, procs, log_dir)
    finally:
        for proc in procs.values():
            proc.kill()
        router.close()


@dataclass
class Recorded:
    scene: messages.SceneInit
    joint_states: list[messages.JointState]
    images: list[tuple[str, messages.Message]]  # (key, Image or CameraInfo) in time order


@pytest.fixture(scope="module")
def ketchup() -> Recorded:
    end = None
    with RecordingReader(KETCHUP) as reader:
        scene = reader.first("graspstate/scene/init")
        js_first = next(iter(reader.messages(keys=["graspstate/hand/joint_state"])))
        end = js_first.stamp_ns + round(2.5e9)
        jss = [r.message for r in reader.messages(keys=["graspstate/hand/joint_state"],
                                                  end_ns=end)]
        cams = [(r.key, r.message) for r in reader.messages(
            keys=["graspstate/camera/image", "graspstate/camera/info"], end_ns=end)
            if r.message is not None]
    assert isinstance(scene, messages.SceneInit)
    return Recorded(scene, [m for m in jss if isinstance(m, messages.JointState)], cams)


class Collector(Generic[M]):
    """Decoded samples of one key, and a condition to wait on."""

    def __init__(self, session: zenoh.Session, key: str, kind: type[M]) -> None:
        self.items: list[M] = []
        self.cond = threading.Condition()

        def on_sample(sample: zenoh.Sample) -> None:
            msg = messages.decode(kind, sample.payload.to_bytes())
            with self.cond:
                self.items.append(msg)
                self.cond.notify_all()

        self.sub = session.declare_subscriber(key, on_sample)

    def wait(self, predicate: Callable[[list[M]], bool], timeout_s: float = 30.0) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: predicate(self.items), timeout_s), (
                f"timed out with {len(self.items)} samples")

    def close(self) -> None:
        self.sub.undeclare()


def ask(session: zenoh.Session, key: str, request: messages.Message,
        reply: type[messages.M]) -> messages.M | str:
    """The decoded reply, or the error reply's text."""
    for r in session.get(key, payload=messages.encode(request), timeout=10.0):
        if r.ok is not None:
            return messages.decode(reply, r.ok.payload.to_bytes())
        assert r.err is not None
        return r.err.payload.to_string()
    raise AssertionError(f"no reply on {key}")


# --------------------------------------------------------------------------- kinematics, torque

def test_kinematics_and_torque_answer_as_their_cores(pipeline: Pipeline, ketchup: Recorded) -> None:
    hand, obj = load_models(ketchup.scene)
    X = ketchup.scene.X_PO_init.matrix()
    kin, tq = KinematicsCore(hand, obj), TorqueCore.for_hand(hand)
    cfg = EkfConfig().torque_config()
    for js in ketchup.joint_states[::100]:
        q = np.asarray(js.q_rad)
        query = messages.ContactQuery(stamp_ns=js.stamp_ns, hand_model=ketchup.scene.hand_model,
                                      object_model=ketchup.scene.object_model,
                                      X_PO=X.ravel().tolist(), q_rad=q.tolist(),
                                      max_distance_m=0.01)
        got = ask(pipeline.router, f"{NS}/kinematics/query", query, messages.CandidateSet)
        assert isinstance(got, messages.CandidateSet), got
        want = kin.candidates(X, q, 0.01)
        assert got.stamp_ns == js.stamp_ns
        assert got.candidates == want.to_arrays(hand)  # float64 all the way: equal, not close
        assert len(want) > 0
        for keep in (Keep.FINGER_NEAREST, Keep.TOUCHING):  # the service honours the query's keep
            kept = ask(pipeline.router, f"{NS}/kinematics/query",
                       msgspec.structs.replace(query, keep=keep.value), messages.CandidateSet)
            assert isinstance(kept, messages.CandidateSet), kept
            assert kept.candidates == kin.candidates(X, q, 0.01, keep).to_arrays(hand)
        tq_query = messages.TorqueQuery(
            stamp_ns=js.stamp_ns, hand_model=ketchup.scene.hand_model, candidates=got.candidates,
            tau_Nm=list(js.tau_Nm or []), friction_angle_rad=cfg.friction_angle_rad,
            force_threshold_N=cfg.force_threshold_N, rcond=cfg.rcond)
        forces = ask(pipeline.router, f"{NS}/torque/query", tq_query, messages.TorqueForces)
        assert isinstance(forces, messages.TorqueForces), forces
        accepted, all_forces = infer_torque_contacts(want, np.asarray(js.tau_Nm), tq.chains, cfg)
        assert forces.accepted == accepted.tolist()
        assert np.array_equal(np.asarray(forces.forces_N).reshape(-1, 3), all_forces)


def test_a_bad_query_gets_an_error_reply_naming_the_problem(pipeline: Pipeline,
                                                            ketchup: Recorded) -> None:
    X = np.eye(4).ravel().tolist()
    bad_model = messages.ContactQuery(stamp_ns=1, hand_model="graspstate_hand",
                                      object_model="no_such_object", X_PO=X,
                                      q_rad=[0.0] * 16, max_distance_m=0.01)
    text = ask(pipeline.router, f"{NS}/kinematics/query", bad_model, messages.CandidateSet)
    assert isinstance(text, str) and "no_such_object" in text
    wrong_q = messages.ContactQuery(stamp_ns=1, hand_model=ketchup.scene.hand_model,
                                    object_model="ketchup", X_PO=X, q_rad=[0.0] * 3,
                                    max_distance_m=0.01)
    text = ask(pipeline.router, f"{NS}/kinematics/query", wrong_q, messages.CandidateSet)
    assert isinstance(text, str) and "q_rad" in text
    for r in pipeline.router.get(f"{NS}/torque/query", payload=b"\x93garbage", timeout=10.0):
        assert r.err is not None and "TorqueQuery" in r.err.payload.to_string()
    assert pipeline.procs["kinematics"].running() and pipeline.procs["torque"].running()


# ------------------------------------------------------------------------------------- fusion

def _feed_joint_states(pipeline: Pipeline, ketchup: Recorded, node: str,
                       jss: list[messages.JointState], with_images: bool = False,
                       scene: messages.SceneInit | None = None) -> None:
    """Publish the scene and the joint states in lockstep with ``node``'s progress (and the
    images, each before the first joint state after it)."""
    key, scene_key = f"{NS}/hand/joint_state", f"{NS}/scene/init"
    nodes = [node, "vision"] if with_images else [node]
    progress = {n: Collector(pipeline.router, f"{NS}/progress/{n}", messages.Progress)
                for n in nodes}
    pubs = {k: transport.declare_publisher(pipeline.router, f"{NS}/{k}", block=True)
            for k in ("scene/init", "hand/joint_state", "camera/image", "camera/info")}
    for c in progress.values():  # the counts before this feed (reported every status period)
        c.wait(lambda items: bool(items), 5.0)
    scenes = {n: c.items[-1].handled.get(scene_key, 0) for n, c in progress.items()}
    pubs["scene/init"].put(messages.encode(scene or ketchup.scene))
    for n, c in progress.items():  # a barrier: the run started before any of its data goes out
        c.wait(lambda items, n=n: items[-1].handled.get(scene_key, 0) > scenes[n])  # type: ignore[misc]
    base = progress[node].items[-1].handled.get(key, 0)
    images = list(ketchup.images) if with_images else []
    for i, js in enumerate(jss):
        while images and images[0][1].stamp_ns <= js.stamp_ns:
            k, msg = images.pop(0)
            pubs[k.removeprefix(f"{NS}/")].put(messages.encode(msg))
        pubs["hand/joint_state"].put(messages.encode(js))
        count = base + i + 1
        progress[node].wait(lambda items, c=count: items[-1].handled.get(key, 0) >= c)  # type: ignore[misc]
    for c in progress.values():
        c.close()
    for p in pubs.values():
        p.undeclare()


def test_fusion_over_zenoh_equals_the_in_process_estimator(pipeline: Pipeline,
                                                           ketchup: Recorded) -> None:
    jss = ketchup.joint_states[:300]
    estimates = Collector(pipeline.router, f"{NS}/fusion/estimate", messages.GraspEstimate)
    _feed_joint_states(pipeline, ketchup, "fusion", jss)
    estimates.wait(lambda items: len({e.stamp_ns for e in items if e.mode == "joints+torque"
                                      and "interim" not in e.flags}) >= len(jss))
    got = [e for e in estimates.items if e.mode == "joints+torque"]
    estimates.close()
    hand, obj = load_models(ketchup.scene)
    ekf = GraspEKF(hand, obj, ketchup.scene, "joints+torque", contact_messages="fused")
    want = [ekf.step(js) for js in jss]
    # Each fusion step's joint state first gets an interim (predicted) estimate, then the fused
    # one flagged corrected; the last estimate per stamp is the in-process one, bit for bit.
    final = {e.stamp_ns: e for e in got}
    assert list(final) == [js.stamp_ns for js in jss]
    interim = {e.stamp_ns for e in got if "interim" in e.flags}
    for g, w in zip(final.values(), want, strict=True):
        assert w is not None
        assert g.X_PO == w.X_PO and g.pose_covariance == w.pose_covariance  # bit for bit
        assert g.contacts == w.contacts
        assert [f for f in g.flags if f != "corrected"] == w.flags
        assert ("corrected" in g.flags) == (g.stamp_ns in interim)
        if g.stamp_ns in interim:
            assert "predicted" not in w.flags  # only fusion steps wait for queries
    fused = [w for w in want if w is not None and "predicted" not in w.flags]
    assert len(interim) == len(fused) - 1  # all but the first step (nothing to extrapolate)


def test_interim_estimates_in_real_time_end_as_the_in_process_estimator(
        pipeline: Pipeline, ketchup: Recorded) -> None:
    """Joint states at the recorded 200 Hz on the wall clock (not in lockstep): while a fusion
    step waits for its queries the next joint states get interim estimates, and the last
    estimate per stamp is still the in-process one, bit for bit."""
    jss = ketchup.joint_states[250:650]  # the grasp closing: fusion steps with contacts
    rerun = msgspec.structs.replace(ketchup.scene, stamp_ns=ketchup.scene.stamp_ns + 2)
    _feed_joint_states(pipeline, ketchup, "fusion", [], scene=rerun)
    estimates = Collector(pipeline.router, f"{NS}/fusion/estimate", messages.GraspEstimate)
    pub = transport.declare_publisher(pipeline.router, f"{NS}/hand/joint_state", block=True)
    time.sleep(0.3)
    start = time.perf_counter()
    for i, js in enumerate(jss):
        while time.perf_counter() < start + i * 0.005:
            time.sleep(0.0005)
        pub.put(messages.encode(js))
    mode = "joints+torque"
    estimates.wait(lambda items: len({e.stamp_ns for e in items if e.mode == mode
                                      and "interim" not in e.flags}) >= len(jss))
    got = [e for e in estimates.items if e.mode == mode]
    estimates.close()
    pub.undeclare()
    hand, obj = load_models(ketchup.scene)
    ekf = GraspEKF(hand, obj, rerun, mode, contact_messages="fused")
    want = [ekf.step(js) for js in jss]
    final = {e.stamp_ns: e for e in got}  # the last per stamp (an interim estimate of a
    assert sorted(final) == [js.stamp_ns for js in jss]  # newer stamp may come before it)
    for g, w in zip((final[js.stamp_ns] for js in jss), want, strict=True):
        assert w is not None and "interim" not in g.flags
        assert g.X_PO == w.X_PO and g.pose_covariance == w.pose_covariance  # bit for bit
    interim = [e for e in got if "interim" in e.flags]
    assert interim, "no fusion step ran on the worker"
    assert all("corrected" in final[e.stamp_ns].flags for e in interim)


def test_fusion_rejects_bad_and_out_of_order_input_and_keeps_its_estimate(
        pipeline: Pipeline, ketchup: Recorded) -> None:
    jss = ketchup.joint_states[:40]
    # a SceneInit with a new stamp starts a new run (the module's other tests fed this node)
    rerun = msgspec.structs.replace(ketchup.scene, stamp_ns=ketchup.scene.stamp_ns + 1)
    _feed_joint_states(pipeline, ketchup, "fusion", jss, scene=rerun)
    status = Collector(pipeline.router, f"{NS}/status/fusion", messages.ServiceStatus)
    estimates = Collector(pipeline.router, f"{NS}/fusion/estimate", messages.GraspEstimate)
    progress = Collector(pipeline.router, f"{NS}/progress/fusion", messages.Progress)
    pub = transport.declare_publisher(pipeline.router, f"{NS}/hand/joint_state", block=True)
    time.sleep(0.3)
    pub.put(b"not msgpack")
    pub.put(messages.encode(jss[10]))  # older than the newest one fused
    nan = messages.encode(jss[-1])  # a valid message whose bytes are then broken: not decodable
    pub.put(nan[:-3])
    progress.wait(lambda items: len(items) >= 3)
    status.wait(lambda items: any(s.rejected.get("bad_message", 0) >= 2
                                  and s.rejected.get("out_of_order", 0) >= 1 for s in items),
                timeout_s=5.0)
    mine = lambda: [e for e in estimates.items if e.mode == "joints+torque"]  # noqa: E731
    assert mine() == []  # nothing published for rejected input
    follow = ketchup.joint_states[40]
    pub.put(messages.encode(follow))
    wait_until(mine, 30.0, "the estimate after the rejected input")
    assert mine()[0].stamp_ns == follow.stamp_ns
    for c in (status, estimates, progress):
        c.close()
    assert pipeline.procs["fusion"].running()


def test_vision_and_fusion_fuse_tags_late_and_republish_corrected(pipeline: Pipeline,
                                                                  ketchup: Recorded) -> None:
    features = Collector(pipeline.router, f"{NS}/vision/features", messages.FeatureSet)
    estimates = Collector(pipeline.router, f"{NS}/fusion/estimate", messages.GraspEstimate)
    progress = Collector(pipeline.router, f"{NS}/progress/fusion-tag", messages.Progress)
    jss = ketchup.joint_states[:400]  # 2 s: 20 images
    # in-process: the tag features of the same images
    hand, obj = load_models(ketchup.scene)
    want = tag_feature_sets(KETCHUP, obj, 0, end_ns=jss[-1].stamp_ns).sets
    fkey = f"{NS}/vision/features"
    progress.wait(lambda items: bool(items), 5.0)  # (every status period at the latest)
    base = progress.items[-1].handled.get(fkey, 0)
    _feed_joint_states(pipeline, ketchup, "fusion-tag", jss, with_images=True)
    n_images = len([k for k, m in ketchup.images if k.endswith("camera/image")
                    and m.stamp_ns <= jss[-1].stamp_ns])
    wait_until(lambda: len(features.items) >= len(want), 30.0, "feature sets",
               pipeline.procs["vision"])
    # every set handled by fusion (fused at its stamp, by rollback when it came late)
    progress.wait(lambda items: items[-1].handled.get(fkey, 0) >= base + len(want))
    progress.close()
    got = [f for f in features.items if f.stamp_ns <= jss[-1].stamp_ns]
    assert len(want) == len(got) > 0 and n_images >= len(got)
    for g, w in zip(got, want, strict=True):
        assert g.camera == "graspstate/camera"
        assert (g.stamp_ns, g.pixels_px, g.points_O) == (w.features.stamp_ns,
                                                         w.features.pixels_px, w.features.points_O)
    # Estimates and progress travel on different keys, in no guaranteed order: wait for the
    # last joint state's estimate, then for the corrected ones still in flight.
    def tagged() -> list[messages.GraspEstimate]:
        return [e for e in estimates.items if e.mode == "joints+torque+apriltag"]

    wait_until(lambda: any(e.stamp_ns == jss[-1].stamp_ns for e in tagged()), 30.0,
               "the last joint state's estimate", pipeline.procs["fusion-tag"])
    seen = -1
    while seen != len(tagged()):
        seen = len(tagged())
        time.sleep(0.3)
    tag = tagged()
    corrected = [e for e in tag if "corrected" in e.flags]
    assert corrected, "late feature sets re-ran later joint states"
    # the last estimate published for each stamp equals the in-process filter given every set
    # at its capture time
    last: dict[int, messages.GraspEstimate] = {}
    for e in tag:
        last[e.stamp_ns] = e
    ekf = GraspEKF(hand, obj, ketchup.scene, "joints+torque+apriltag")
    sets = list(want)
    for js in jss:
        ekf.step(js)
        while sets and sets[0].features.stamp_ns <= js.stamp_ns:
            s = sets.pop(0)
            ekf.fuse_features(s.camera, s.features)
    final = last[jss[-1].stamp_ns]
    state = ekf.state
    assert state is not None
    status = Collector(pipeline.router, f"{NS}/status/fusion-tag", messages.ServiceStatus)
    status.wait(lambda items: bool(items), 5.0)
    assert np.allclose(final.X_PO.matrix(), state.X_PO, atol=1e-9), (
        status.items[-1].rejected, final.features_fused, ekf.stats)
    status.close()
    estimates.close()
    features.close()


# ------------------------------------------------------------------------------ status, signals

def test_status_counts_once_a_period_and_sigterm_exits_zero(pipeline: Pipeline,
                                                            tmp_path: Path) -> None:
    status = Collector(pipeline.router, f"{NS}/status/fusion-tag", messages.ServiceStatus)
    status.wait(lambda items: len(items) >= 2, timeout_s=5.0)
    s = status.items[-1]
    assert (s.service, s.node, s.state) == ("fusion", "fusion-tag", "running")
    assert s.pid == pipeline.procs["fusion-tag"].pid
    status.close()
    proc = GraspstateProcess(["service", "torque", "--node", "torque-2", "--connect",
                              pipeline.endpoint], tmp_path, "torque2")
    with proc:
        wait_for_service(pipeline.router, "torque-2", proc)
        assert proc.stop(sig=signal.SIGTERM) == 0, proc.logs()


@pytest.mark.parametrize("argv, expected", [
    (["fusion", "--estimator", "joints+magic"], "unknown mode 'joints+magic'"),
    (["vision", "--sources", "apriltag,lidar"], "--sources 'apriltag,lidar'"),
    (["kinematics", "--node", "a/b*"], "--node 'a/b*'"),
])
def test_bad_configuration_is_one_line_and_exit_2(argv: list[str], expected: str,
                                                  tmp_path: Path) -> None:
    with GraspstateProcess(["service", *argv], tmp_path) as proc:
        assert proc.wait(30.0) == 2
        err = proc.stderr().strip().splitlines()
        assert len(err) == 1 and expected in err[0], proc.logs()


@pytest.mark.slow
def test_extracted_features_render_the_view_fusion_answers(pipeline: Pipeline,
                                                           tmp_path: Path) -> None:
    """vision --sources extracted asks fusion for the estimate at each image's capture time,
    renders it, matches the real image against it and publishes the sets, which fusion fuses
    (water: the cap and the label give extracted features; ketchup's print does not): the same
    estimates as the in-process path."""
    from graspstate.cli.demo_pipeline import play_recording

    ep = pipeline.endpoint
    nodes = {"fusion-x": ["fusion", "--estimator", "joints+torque+features", "--node",
                          "fusion-x", "--output-view", "fusion/x/view"],
             "vision-x": ["vision", "--sources", "extracted", "--node", "vision-x",
                          "--input-view", "fusion/x/view"]}
    procs = [GraspstateProcess(["service", *argv, "--connect", ep], tmp_path, node)
             for node, argv in nodes.items()]
    status = Collector(pipeline.router, f"{NS}/status/*", messages.ServiceStatus)
    try:
        for node, proc in zip(nodes, procs, strict=True):
            wait_for_service(pipeline.router, node, proc, timeout_s=60.0)
        result = play_recording(pipeline.router, NS, REPO / "recordings" / "water.mcap",
                                list(nodes), tmp_path, duration_s=6.0, camera_lead_s=None)
        played = time.time_ns()  # statuses stamped later count everything the play sent
        status.wait(lambda items: {s.node for s in items if s.stamp_ns > played} >= set(nodes),
                    timeout_s=10.0)
    finally:
        for proc in procs:
            proc.kill()
        status.close()
    last = {s.node: s for s in status.items if s.stamp_ns > played}
    assert last["fusion-x"].sent.get(f"{NS}/fusion/x/view", 0) >= 40  # a view per image
    assert last["vision-x"].sent.get(f"{NS}/vision/features", 0) >= 5  # sets were extracted
    # every set reached fusion and none was turned away (too old, no camera, ...)
    assert last["fusion-x"].received.get(f"{NS}/vision/features", 0) >= (
        last["vision-x"].sent[f"{NS}/vision/features"])
    turned_away = {k: v for k, v in last["fusion-x"].rejected.items()
                   if k != "source_not_fused"}  # (the fixture's AprilTag sets, same key)
    assert not turned_away, turned_away
    res = {r.mode: r for r in result.results}["joints+torque+features"]  # (others: fixture's)
    assert res.steps == 1201
    # Each view waited for the joint states and the sets before it (FusionCore.view_ready), and
    # each image and set for its own camera info (InfoPairing): the views, the sets and so every
    # estimate are those of the in-process path with each set handed over at its capture (no
    # emulated latency), to the last bit, whatever the processes' timing.
    assert "query_not_ready" not in last["fusion-x"].rejected
    offline: dict[int, messages.GraspEstimate] = {}

    def keep(_mode: Mode, est: messages.GraspEstimate) -> None:
        offline[est.stamp_ns] = est

    evaluate_recording(REPO / "recordings" / "water.mcap", [Mode.JOINTS_TORQUE_FEATURES],
                       duration_s=6.0, vision_latency_ms=0.0, sink=keep)
    published: dict[int, messages.GraspEstimate] = {}
    for rec in RecordingReader(tmp_path / "water-pipeline.mcap").messages(
            keys=[f"{NS}/eval/joints+torque+features/estimate"]):
        assert isinstance(rec.message, messages.GraspEstimate)
        published[rec.stamp_ns] = rec.message  # the last one of a stamp counts
    assert sorted(published) == sorted(offline)
    assert published[max(published)].feature_sets_fused >= 5
    for stamp, est in offline.items():
        got = published[stamp]
        assert (got.X_PO, got.pose_covariance, got.bias_rad) == (
            est.X_PO, est.pose_covariance, est.bias_rad), f"estimate at {stamp} ns"


class _RecordingQueriers:
    """Stands in for the Zenoh queriers: answers contact queries with the kinematics core in
    this process and keeps each request."""

    kinematics_key = "test/kinematics/query"
    torque_key = "test/torque/query"

    def __init__(self) -> None:
        self.requests: list[messages.ContactQuery] = []
        self.kinematics, self.torque = KinematicsAnswers(), TorqueAnswers()

    def ask(self, torque: bool, request: messages.Message,
            reply_type: type[messages.M]) -> messages.M:
        reply: messages.Message
        if torque:
            reply = self.torque.answer(messages.decode(messages.TorqueQuery,
                                                       messages.encode(request)))
        else:
            assert isinstance(request, messages.ContactQuery)
            self.requests.append(request)
            reply = self.kinematics.answer(messages.decode(messages.ContactQuery,
                                                           messages.encode(request)))
        return messages.decode(reply_type, messages.encode(reply))


@pytest.mark.parametrize(("mode", "keep"), [(Mode.JOINTS, Keep.TOUCHING),
                                            (Mode.JOINTS_TORQUE, Keep.FINGER_NEAREST)])
def test_remote_contacts_ask_for_the_mode_s_candidates(ketchup: Recorded, mode: Mode,
                                                       keep: Keep) -> None:
    """The fusion service's contact source puts the estimator's keep and touch distance into
    its queries, and gets the in-process candidates back."""
    hand, obj = load_models(ketchup.scene)
    config = EkfConfig(touch_distance_m=0.001)
    queriers = _RecordingQueriers()
    remote = RemoteContacts(queriers, hand, ketchup.scene)  # type: ignore[arg-type]
    f = GraspEKF(hand, obj, ketchup.scene, mode, config, contacts=remote)
    assert f.candidate_keep is keep
    js = ketchup.joint_states[len(ketchup.joint_states) // 2]
    assert f.state is None and f.step(js) is not None and f.state is not None
    assert queriers.requests  # the first step's search (and its IEKF iterates)
    for request in queriers.requests:
        assert (request.keep, request.touch_distance_m) == (keep.value, 0.001)
    request = queriers.requests[0]
    q = np.asarray(request.q_rad)
    want = KinematicsCore(hand, obj).candidates(f.scene.X_PO_init.matrix(), q, 0.01, keep, 0.001)
    got = remote.candidates(f.scene.X_PO_init.matrix(), q, 0.01, keep, 0.001)
    assert got.to_arrays(hand) == want.to_arrays(hand)
