"""The fusion service's main loop with interim estimates (``fusion --interim``), without Zenoh:
a stand-in shell feeds it joint states on the wall clock and records what it publishes, and the
contact source is the in-process one, slowed down like a remote one and failing on demand."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from graspstate.common import messages
from graspstate.common.estimation.contact_source import ContactSourceError, LocalContacts
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import find_key, load_models
from graspstate.common.recording import RecordingReader
from graspstate.services.fusion.core import FusionCore
from graspstate.services.fusion.service import _Loop
from graspstate.services.shell import Input

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "ketchup.mcap"
JS_KEY, SCENE_KEY, STOP = "ns/hand/joint_state", "ns/scene/init", "@test/stop"


class StandInShell:
    """What ``_Loop`` uses of a ServiceShell: a queue of inputs, publish, handled, post."""

    def __init__(self) -> None:
        self.queue: queue.Queue[Input] = queue.Queue()
        self.published: list[messages.GraspEstimate] = []
        self.handled_log: list[tuple[str, int, str | None]] = []

    held_queries = 0  # no view queryable here

    def inputs(self, idle: Any = None) -> Iterator[Input]:
        while True:
            item = self.queue.get(timeout=30.0)
            if item.key == STOP:
                return
            yield item

    def post(self, key: str, data: bytes = b"") -> None:
        self.queue.put(Input(key, data, time.perf_counter()))

    def publish(self, _pub: Any, msg: messages.GraspEstimate) -> None:
        self.published.append(msg)

    def handled(self, item: Input, stamp_ns: int, *, rejected: str | None = None) -> None:
        self.handled_log.append((item.key, stamp_ns, rejected))

    def queue_depth(self) -> int:
        return self.queue.qsize()


class SlowContacts(LocalContacts):
    """In-process contacts that take ``delay_s`` per candidate search (a remote round trip) and
    fail for the joints of the stamps in ``fail_at`` (set by the test)."""

    def __init__(self, hand: Any, obj: Any, delay_s: float, fail_q: list[np.ndarray]) -> None:
        super().__init__(hand, obj)
        self.delay_s, self.fail_q = delay_s, fail_q

    def candidates(self, X_PO: Any, q_rad: Any, max_distance_m: float, *args: Any) -> Any:
        time.sleep(self.delay_s)
        if any(np.allclose(q_rad, q, atol=0, rtol=0) for q in self.fail_q):
            raise ContactSourceError("kinematics/query: no reply (test)")
        return super().candidates(X_PO, q_rad, max_distance_m, *args)


@pytest.fixture(scope="module")
def ketchup() -> tuple[messages.SceneInit, list[messages.JointState]]:
    reader = RecordingReader(RECORDING)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", RECORDING))
    assert isinstance(scene, messages.SceneInit)
    joints = [r.message for r in reader.messages(keys=[find_key(keys, "hand/joint_state",
                                                                RECORDING)])]
    return scene, [j for j in joints if isinstance(j, messages.JointState)][300:420]


def test_interim_loop_ends_as_the_estimator_and_keeps_a_rejected_steps_interim(ketchup) -> None:
    """Joint states at 200 Hz, fusion steps slowed to ~20 ms: interim estimates for those that
    arrive meanwhile, their final estimates flagged corrected and equal to the estimator's; a
    step whose contacts fail keeps its interim estimate as its last; the input stream ends
    during a step, whose result and backlog still come out; every input counted once."""
    scene, jss = ketchup
    hand, obj = load_models(scene)
    # Which joint state's step fails: the third fusion step; its contact search is asked at
    # the measured joints minus the biases before it, found by stepping the estimator alone.
    probe = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, contact_messages=False)
    fusing, fail_q = [], []
    for k, js in enumerate(jss):
        if k > 0 and probe.fusion_due(js.stamp_ns):
            fusing.append(k)
            if len(fusing) == 3:
                assert probe.state is not None
                fail_q.append(np.asarray(js.q_rad) - probe.state.bias_rad)
                continue  # a failed step leaves the estimator as it was: the next one fuses
        probe.advance(js)
    failing = fusing[2]
    bad_stamp = jss[failing].stamp_ns
    jss = jss[:fusing[-1] + 1]  # the last input is a fusion step: the stream ends during it

    def factory(h: Any, o: Any, _s: Any) -> SlowContacts:
        return SlowContacts(h, o, 0.01, fail_q)

    core = FusionCore(Mode.JOINTS_TORQUE, contacts=factory, contact_messages="fused")
    shell = StandInShell()
    kinds = {JS_KEY: messages.JointState, SCENE_KEY: messages.SceneInit}
    loop = _Loop(shell, core, kinds, None, threading.Lock(), interim=True)  # type: ignore[arg-type]

    def feed() -> None:
        shell.queue.put(Input(SCENE_KEY, messages.encode(scene), time.perf_counter()))
        time.sleep(0.2)  # the run starts, its contact source is made
        start = time.perf_counter()
        for k, js in enumerate(jss):
            while time.perf_counter() < start + k * 0.005:
                time.sleep(0.0005)
            if k == len(jss) - 1:
                time.sleep(0.2)  # the loop catches up: the last step goes to the worker
            shell.queue.put(Input(JS_KEY, messages.encode(js), time.perf_counter()))
        time.sleep(0.003)  # the last step is on the worker (it takes >= 10 ms)
        shell.queue.put(Input(STOP, b"", time.perf_counter()))

    producer = threading.Thread(target=feed)
    producer.start()
    loop.run()
    producer.join()

    ref = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, contact_messages="fused")
    want = {js.stamp_ns: ref.step(js) for k, js in enumerate(jss) if k != failing}
    final: dict[int, messages.GraspEstimate] = {}
    for est in shell.published:
        final[est.stamp_ns] = est
    interim = {e.stamp_ns for e in shell.published if "interim" in e.flags}
    assert interim, "no step ran on the worker"
    assert set(final) == {js.stamp_ns for js in jss}
    for stamp, w in want.items():
        g = final[stamp]
        assert w is not None and "interim" not in g.flags, stamp
        assert g.X_PO == w.X_PO and g.pose_covariance == w.pose_covariance
        assert ("corrected" in g.flags) == (stamp in interim)
    assert "interim" in final[bad_stamp].flags  # its step failed: the interim one stands
    # the stream ended while the last step ran on the worker: its result still came out
    assert jss[-1].stamp_ns in interim and "corrected" in final[jss[-1].stamp_ns].flags
    # every input counted once, in arrival order, the failing one as rejected
    assert [s for k, s, _ in shell.handled_log if k == JS_KEY] == [js.stamp_ns for js in jss]
    rejected = [(s, r) for k, s, r in shell.handled_log if r is not None]
    assert rejected == [(bad_stamp, "contacts_unavailable")]
