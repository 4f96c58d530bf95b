"""``graspstate service sim``: the simulator live on Zenoh, as a real process on loopback.

The live run is checked against ``graspstate sim --out`` with the same flags (the same stamps
and payload bytes: MuJoCo, the driver's noise and JPEG are deterministic across processes), for
its real-time pacing, the truth keys, the re-sent SceneInit, a looped run's clock and the exit
codes. Everything is real: MuJoCo, OSMesa, Zenoh, two processes.
"""

from __future__ import annotations

import itertools
import signal
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from graspstate.common import messages as m
from graspstate.common import transport
from graspstate.common.recording import RecordingReader
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_until
from tests.helpers import zenoh_session as session_on

NS = "graspstate"
PROBE = "sim_probe"  # the test's liveliness token; the service waits for it (--wait-for)
RUN = ["ketchup", "--duration", "2", "--seed", "3"]
SENSOR_KEYS = {f"{NS}/{k}" for k in ("scene/init", "hand/joint_state", "camera/info",
                                     "camera/image")}
TRUTH = {m.truth_key(NS, k) for k in m.TRUTH_KEYS}
LATCHED = {f"{NS}/scene/init", m.truth_key(NS, "run")}

pytestmark = pytest.mark.slow


class Listener:
    """Every PUT on ``**`` with its arrival time (``time.monotonic`` s), from Zenoh's threads."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self.samples: list[tuple[float, str, bytes]] = []
        self._sub = session.declare_subscriber("**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            with self._lock:
                self.samples.append((time.monotonic(), str(sample.key_expr),
                                     sample.payload.to_bytes()))

    def on(self, key: str) -> list[tuple[float, bytes]]:
        with self._lock:
            return [(t, data) for t, k, data in self.samples if k == key]

    def keys(self) -> set[str]:
        with self._lock:
            return {k for _, k, _ in self.samples}


def live_run(tmp_path: Path, args: list[str], *,
             stop_when: Callable[[Listener], bool] | None = None,
             ) -> tuple[Listener, GraspstateProcess]:
    """Run ``graspstate service sim ARGS`` connected to a listening test session (the service
    waits for the test's token, so nothing is published before the subscriber is routed);
    return what arrived and the finished process."""
    port = free_port()
    with session_on(listen=[endpoint(port)]) as session:
        listener = Listener(session)
        with transport.declare_health(session, NS, PROBE), GraspstateProcess(
                ["service", "sim", *args, "--connect", endpoint(port), "--wait-for", PROBE],
                tmp_path, "sim_service") as proc:
            if stop_when is not None:
                wait_until(lambda: stop_when(listener), 60.0, "the stop condition", proc)
                proc.send(signal.SIGTERM)
            proc.wait(90.0)
        time.sleep(0.2)  # the last samples in flight
    return listener, proc


def recorded(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    with RecordingReader(path) as reader:
        for r in reader.messages(decode=False):
            out[r.key].append((r.stamp_ns, r.data))
    return dict(out)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[tuple[int, bytes]]]:
    """``graspstate sim ketchup --duration 2 --seed 3 --out X.mcap``, in its own process."""
    tmp = tmp_path_factory.mktemp("sim_reference")
    out = tmp / "ketchup.mcap"
    with GraspstateProcess(["sim", *RUN, "--out", str(out)], tmp, "sim_reference") as p:
        assert p.wait(120.0) == 0, p.logs()
    return recorded(out)


def test_live_run_is_the_recorded_run_in_real_time(
        tmp_path: Path, reference: dict[str, list[tuple[int, bytes]]]) -> None:
    listener, proc = live_run(tmp_path, RUN)
    assert proc.proc.returncode == 0, proc.logs()
    assert "Traceback" not in proc.stderr(), proc.logs()

    # What a driver publishes below the namespace, truth on truth/NS/... only, and the node's.
    keys = listener.keys()
    assert SENSOR_KEYS | TRUTH <= keys, keys
    node_keys = keys - SENSOR_KEYS - TRUTH  # the shell's status (and progress) of node `sim`
    assert f"{NS}/status/sim" in node_keys, keys
    assert node_keys <= {f"{NS}/status/sim", f"{NS}/progress/sim"}, keys
    for _t, key, data in listener.samples:  # every payload decodes as its key's type
        msg = m.decode(m.type_for_key(key), data)
        assert isinstance(msg, m.GroundTruth | m.RunTruth) == (key in TRUTH), key

    # Message for message the recording of `graspstate sim` with the same flags: same stamps and
    # payload bytes on every key. The latched messages are re-sent once a second, unchanged.
    assert set(reference) == SENSOR_KEYS | TRUTH
    for key, expected in reference.items():
        got = [(m.decode(m.type_for_key(key), d).stamp_ns, d) for _, d in listener.on(key)]
        if key in LATCHED:
            assert len(expected) == 1 and len(got) >= 2, (key, len(got))
            assert set(got) == set(expected), key
        else:
            assert got == expected, (key, len(got), len(expected))

    # The SceneInit comes before the first joint state.
    first = {k: min(t for t, _ in listener.on(k)) for k in (f"{NS}/scene/init",
                                                           f"{NS}/hand/joint_state")}
    assert first[f"{NS}/scene/init"] <= first[f"{NS}/hand/joint_state"]

    # Real-time pacing: the joint states' wall span matches their sensor span (30 %), and none
    # arrives far off its schedule (generous: two shared cores also run the test).
    joints = [(t, m.decode(m.JointState, d).stamp_ns) for t, d in
              listener.on(f"{NS}/hand/joint_state")]
    wall = joints[-1][0] - joints[0][0]
    sensor = (joints[-1][1] - joints[0][1]) * 1e-9
    assert sensor == pytest.approx(2.0, abs=0.01)
    assert wall == pytest.approx(sensor, rel=0.3), (wall, sensor)
    offsets = [(t - joints[0][0]) - (s - joints[0][1]) * 1e-9 for t, s in joints]
    assert min(offsets) > -0.05 and max(offsets) < 0.5, (min(offsets), max(offsets))

    # The last status counts what was sent (the re-sent SceneInits included).
    status = m.decode(m.ServiceStatus, listener.on(f"{NS}/status/sim")[-1][1])
    assert status.service == "sim" and status.node == "sim"
    assert status.sent[f"{NS}/hand/joint_state"] == len(reference[f"{NS}/hand/joint_state"])
    assert status.sent[f"{NS}/scene/init"] == len(listener.on(f"{NS}/scene/init"))


def test_a_looping_run_continues_the_clock_until_sigterm(tmp_path: Path) -> None:
    scene_key, joint_key = f"{NS}/scene/init", f"{NS}/robot/joints"  # joints remapped

    def two_passes(listener: Listener) -> bool:
        stamps = {m.decode(m.SceneInit, d).stamp_ns for _, d in listener.on(scene_key)}
        return len(stamps) >= 2 and len(listener.on(joint_key)) >= 150

    listener, proc = live_run(tmp_path, ["pen", "--duration", "0.5", "--no-camera", "--loop",
                                         "--output-joint-state", "robot/joints"],
                              stop_when=two_passes)
    assert proc.proc.returncode == 0, proc.logs()
    assert "Traceback" not in proc.stderr(), proc.logs()
    assert not listener.on(f"{NS}/hand/joint_state")
    joints = [m.decode(m.JointState, d) for _, d in listener.on(joint_key)]
    stamps = [j.stamp_ns for j in joints]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert [j.seq for j in joints] == list(range(len(joints)))
    scenes = sorted({m.decode(m.SceneInit, d).stamp_ns for _, d in listener.on(scene_key)})
    # The second pass begins after the first's last joint state (0.5 s at 200 Hz: 101 samples).
    assert len(scenes) >= 2 and scenes[1] > stamps[100]


@pytest.mark.parametrize(("args", "says"), [
    (["--scenario", "/no/such/scenario.yaml"], "/no/such/scenario.yaml"),
    (["ketchup", "--joint-rate", "300"], "joint rate 300"),
    (["ketchup", "--object", "no_such_object"], "no_such_object"),
    (["ketchup", "--output-image", "camera/*"], "camera/*"),
])
def test_bad_configuration_exits_2_with_one_line(tmp_path: Path, args: list[str],
                                                 says: str) -> None:
    with GraspstateProcess(["service", "sim", *args, "--listen", endpoint(free_port())],
                           tmp_path) as p:
        assert p.wait(60.0) == 2, p.logs()
    lines = p.stderr().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in lines[0], p.logs()


def test_an_unknown_scenario_exits_2(tmp_path: Path) -> None:
    with GraspstateProcess(["service", "sim", "nosuch"], tmp_path) as p:
        assert p.wait(60.0) == 2, p.logs()
    assert "invalid choice: 'nosuch'" in p.stderr(), p.logs()
