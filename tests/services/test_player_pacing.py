"""The player's timing choices and its pacing by the pipeline's progress: the pacer's rules
without Zenoh, then the player as a real process against a fake paced node on loopback."""

from __future__ import annotations

import queue
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from graspstate.common import messages as m
from graspstate.common import transport
from graspstate.common.recording import RecordingWriter
from graspstate.services.player.core import (
    PaceError,
    ProgressPacer,
    keys_intersect,
    schedule,
)
from graspstate.services.recorder.core import read_stamp_ns
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_until
from tests.helpers import zenoh_session as session_on

NS = "graspstate"
JS, INFO, FEAT = f"{NS}/hand/joint_state", f"{NS}/camera/info", f"{NS}/vision/features"
MS = 1_000_000
T0 = 1_700_000_000_000_000_000
POSE = m.Pose(p_m=[0.0, 0.0, 0.1], quat_wxyz=[1.0, 0.0, 0.0, 0.0])


def progress(handled: dict[str, int], node: str = "fusion") -> m.Progress:
    return m.Progress(stamp_ns=0, node=node, handled=handled)


class FakeClock:
    """A clock that moves ``step`` seconds each time it is read."""

    def __init__(self, step: float = 0.0) -> None:
        self.t = 0.0
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t


# ------------------------------------------------------------------------- the pacer alone
def test_a_node_that_has_not_reported_blocks_everything() -> None:
    pacer = ProgressPacer(["fusion", "vision"], window_s=0.1)
    assert pacer.blocked_by(0) == ["fusion", "vision"]
    assert pacer.unreported() == ["fusion", "vision"]
    assert pacer.on_progress(progress({f"{NS}/hand/**": 0}))
    assert pacer.blocked_by(0) == ["vision"]
    assert not pacer.on_progress(progress({}, node="other"))  # not paced here: ignored
    pacer.on_progress(progress({}, node="vision"))
    assert pacer.blocked_by(0) is None and pacer.unreported() == []
    assert "no Progress" in ProgressPacer(["x"]).describe("x")


def test_the_window_lets_the_player_run_ahead_by_so_much_recorded_time() -> None:
    pacer = ProgressPacer(["fusion"], window_s=0.010)
    pacer.on_progress(progress({f"{NS}/hand/**": 0}))
    for t in (0, 5 * MS):  # nothing handled yet, but within the window
        assert pacer.blocked_by(t) is None
        pacer.published(JS, t)
    # A message at 10 ms needs everything up to 0 ms handled: the first joint state.
    assert pacer.blocked_by(10 * MS) == ["fusion"]
    assert pacer.pending("fusion", 10 * MS) == {JS: (0, 1)}
    assert pacer.describe("fusion", 10 * MS) == f"{JS}: handled 0 of 1"
    pacer.on_progress(progress({JS: 1}))
    assert pacer.blocked_by(10 * MS) is None
    pacer.published(JS, 10 * MS)
    assert pacer.blocked_by(15 * MS) == ["fusion"]  # 0 and 5 ms
    assert pacer.blocked_by(None) == ["fusion"]  # the end: all three
    assert pacer.pending("fusion") == {JS: (1, 3)}
    pacer.on_progress(progress({JS: 3}))
    assert pacer.blocked_by(None) is None
    pacer.on_progress(progress({JS: 2}))  # a late, older report changes nothing
    assert pacer.blocked_by(None) is None


def test_a_node_paces_only_the_keys_it_reported() -> None:
    pacer = ProgressPacer(["fusion", "vision"], window_s=0.0)
    pacer.on_progress(progress({f"{NS}/hand/*": 0}))  # fusion: joint states
    pacer.on_progress(progress({FEAT: 0}, node="vision"))  # vision: exact key, nothing else
    pacer.published(JS, 0)
    pacer.published(INFO, 0)
    pacer.published(f"truth/{NS}/ground_truth", 0)
    assert pacer.pending("fusion", 0) == {JS: (0, 1)}
    assert pacer.pending("vision", 0) == {}
    assert pacer.blocked_by(0) == ["fusion"]
    # A node that reports a key it did not subscribe to beforehand starts pacing it.
    pacer.on_progress(progress({INFO: 0}, node="vision"))
    assert pacer.blocked_by(0) == ["fusion", "vision"]
    assert keys_intersect(f"{NS}/**", JS) and keys_intersect(JS, JS)
    assert not keys_intersect(f"{NS}/camera/*", JS) and not keys_intersect(JS, INFO)


def test_counts_start_at_the_first_publish_on_a_key() -> None:
    # A node left running from an earlier replay has handled 500 joint states already.
    pacer = ProgressPacer(["fusion"], window_s=0.0)
    pacer.on_progress(progress({JS: 500}))
    pacer.published(JS, 0)
    assert pacer.pending("fusion", 0) == {JS: (0, 1)}
    pacer.on_progress(progress({JS: 501}))
    assert pacer.blocked_by(None) is None


def test_a_new_pass_keeps_the_counts_of_the_earlier_ones() -> None:
    pacer = ProgressPacer(["fusion"], window_s=0.0)
    pacer.on_progress(progress({JS: 0}))
    for t in (0, 5 * MS):
        pacer.published(JS, t)
    pacer.on_progress(progress({JS: 2}))
    pacer.new_pass()
    pacer.published(JS, 0)
    assert pacer.pending("fusion", 0) == {JS: (2, 3)}
    assert pacer.blocked_by(5 * MS) == ["fusion"]
    pacer.on_progress(progress({JS: 3}))
    assert pacer.blocked_by(5 * MS) is None


def test_wait_returns_when_progress_comes_from_another_thread() -> None:
    pacer = ProgressPacer(["fusion"], window_s=0.0)
    pacer.on_progress(progress({JS: 0}))
    pacer.published(JS, 0)
    timer = threading.Timer(0.05, lambda: pacer.on_progress(progress({JS: 1})))
    timer.start()
    t0 = time.monotonic()
    assert pacer.wait(0, first_timeout_s=10.0, stall_timeout_s=10.0)
    assert time.monotonic() - t0 < 2.0
    timer.join()


def test_wait_stops_on_the_flag_and_on_cancel() -> None:
    pacer = ProgressPacer(["fusion"])
    stop = threading.Event()
    threading.Timer(0.05, stop.set).start()
    assert not pacer.wait(0, first_timeout_s=60.0, stall_timeout_s=60.0, stop=stop.is_set,
                          poll_s=0.01)
    threading.Timer(0.05, pacer.cancel).start()
    assert not pacer.wait(0, first_timeout_s=60.0, stall_timeout_s=60.0)
    assert not pacer.wait_for_progress(1.0)


def test_wait_raises_naming_a_silent_or_stalled_node() -> None:
    pacer = ProgressPacer(["fusion", "vision"], window_s=0.0, clock=FakeClock(step=1.0))
    pacer.on_progress(progress({JS: 0}))
    with pytest.raises(PaceError, match=r"`vision` sent no Progress in 5\.0 s") as err:
        pacer.wait(0, first_timeout_s=5.0, stall_timeout_s=100.0, poll_s=0.001)
    assert err.value.node == "vision"
    pacer.on_progress(progress({}, node="vision"))
    pacer.published(JS, 0)
    pacer.published(JS, 1)
    with pytest.raises(PaceError, match=rf"`fusion` made no progress for 3\.0 s; not handled "
                                        rf"yet: {JS}: handled 0 of 2") as err:
        pacer.wait(None, first_timeout_s=5.0, stall_timeout_s=3.0, poll_s=0.001)
    assert err.value.node == "fusion"


def test_pacer_rejects_bad_settings() -> None:
    for nodes, window in (([], 0.1), (["a", "a"], 0.1), (["a"], -1.0), (["a"], float("nan"))):
        with pytest.raises(ValueError, match="pace"):
            ProgressPacer(nodes, window)


def test_schedule_by_receive_times() -> None:
    from graspstate.common.recording import RecordedMessage

    recs = [RecordedMessage("a", 0, b"", None, T0), RecordedMessage("b", 10 * MS, b"", None,
                                                                    T0 + 500 * MS)]
    assert [p.offset_s for p in schedule(recs, 1.0)] == pytest.approx([0.0, 0.01])
    assert [p.offset_s for p in schedule(recs, 1.0, "receive")] == pytest.approx([0.0, 0.5])
    assert [p.time_ns for p in schedule(recs, 1.0, "receive")] == [T0, T0 + 500 * MS]
    with pytest.raises(ValueError, match="timing"):
        list(schedule(recs, 1.0, "wall"))  # type: ignore[arg-type]


# ------------------------------------------------------------------------ real processes
def joint_recording(path: Path, n: int, period_ms: int = 5) -> list[int]:
    """``n`` joint states ``period_ms`` apart and a camera info every 100 ms; the stamps."""
    stamps = []
    with RecordingWriter(path) as w:
        for i in range(n):
            stamps.append(T0 + i * period_ms * MS)
            w.write(JS, m.JointState(stamp_ns=stamps[-1], seq=i, names=["a"], q_rad=[0.1]))
            if i * period_ms % 100 == 0:
                w.write(INFO, m.CameraInfo(stamp_ns=stamps[-1], width=4, height=2,
                                           K=[1.0, 0, 2, 0, 1.0, 1, 0, 0, 1], X_PC=POSE))
    return stamps


class FakeNode:
    """A paced node on a test session: subscribes to the joint states, handles them one by one
    (``delay_s`` each, the first ``stop_after`` only), publishes Progress after each, answers
    progress queries, and holds its health token. ``arrivals``: (stamp, handled so far)."""

    def __init__(self, session: zenoh.Session, name: str = "fake", delay_s: float = 0.0,
                 stop_after: int | None = None) -> None:
        self.name = name
        self.delay_s = delay_s
        self.stop_after = stop_after
        self.lock = threading.Lock()
        self.handled = 0
        self.arrivals: list[tuple[int, int]] = []
        self.inbox: queue.Queue[int | None] = queue.Queue()
        self.pub = transport.declare_publisher(session, f"{NS}/progress/{name}", block=True)
        self.sub = session.declare_subscriber(JS, self._on_sample)
        self.queryable = session.declare_queryable(f"{NS}/progress/{name}", self._on_query)
        self.thread = threading.Thread(target=self._work, daemon=True)
        self.thread.start()
        self.token = transport.declare_health(session, NS, name)

    def _progress(self) -> bytes:
        with self.lock:
            handled = {f"{NS}/hand/**": 0, **({JS: self.handled} if self.handled else {})}
        return m.encode(m.Progress(stamp_ns=0, node=self.name, handled=handled))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        stamp = read_stamp_ns(sample.payload.to_bytes())
        with self.lock:
            self.arrivals.append((stamp, self.handled))
        self.inbox.put(stamp)

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, self._progress())

    def _work(self) -> None:
        while self.inbox.get() is not None:
            if self.stop_after is not None and self.handled >= self.stop_after:
                continue
            time.sleep(self.delay_s)
            with self.lock:
                self.handled += 1
            self.pub.put(self._progress())

    def close(self) -> None:
        self.inbox.put(None)
        self.thread.join(5.0)
        for thing in (self.token, self.queryable, self.sub, self.pub):
            thing.undeclare()


@contextmanager
def fake_node(port: int, **kw: float | int | None) -> Iterator[FakeNode]:
    with session_on(listen=[endpoint(port)]) as session:
        node = FakeNode(session, **kw)  # type: ignore[arg-type]
        try:
            yield node
        finally:
            node.close()


@pytest.mark.slow
def test_pacing_keeps_the_player_within_the_window_and_delivers_everything(
        tmp_path: Path) -> None:
    stamps = joint_recording(tmp_path / "in.mcap", 150)
    window_s, delay_s = 0.05, 0.004  # the node is slower than the recording's 5 ms
    port = free_port()
    with fake_node(port, delay_s=delay_s) as node, GraspstateProcess(
            ["service", "player", str(tmp_path / "in.mcap"), "--speed", "0", "--pace", "fake",
             "--pace-window", str(window_s), "--connect", endpoint(port), "--wait-for", "fake"],
            tmp_path) as player:
        assert player.wait(60.0) == 0, player.logs()
        with node.lock:  # the player ends once everything is handled
            assert node.handled == len(stamps), player.logs()
            arrivals = list(node.arrivals)
    assert [s for s, _ in arrivals] == stamps
    leads = []
    for i, (stamp, handled) in enumerate(arrivals):
        due = sum(1 for s in stamps if s <= stamp - window_s * 1e9)
        assert handled >= due, (i, stamp, handled, due)
        leads.append(i - handled)
    assert max(leads) >= 3, leads  # the player did run ahead, as far as the window lets it
    log = player.stderr()
    assert f"{JS}: {len(stamps)}" in log and f"{INFO}: 8" in log, log
    assert "published 158 messages" in log, log


@pytest.mark.slow
def test_a_stalled_paced_node_ends_the_replay_with_exit_1(tmp_path: Path) -> None:
    joint_recording(tmp_path / "in.mcap", 100)
    port = free_port()
    with fake_node(port, stop_after=5) as node, GraspstateProcess(
            ["service", "player", str(tmp_path / "in.mcap"), "--pace", "fake", "--pace-window",
             "0", "--pace-timeout", "1", "--connect", endpoint(port), "--wait-for", "fake"],
            tmp_path) as player:
        assert player.wait(60.0) == 1, player.logs()
        assert node.handled == 5
    errors = [line for line in player.stderr().splitlines() if "ERROR" in line]
    assert len(errors) == 1, player.logs()
    assert ("`fake` made no progress for 1.0 s" in errors[0]
            and f"{JS}: handled 5 of 6" in errors[0] and f"{NS}/progress/fake" in errors[0]), errors


@pytest.mark.slow
def test_a_paced_node_that_never_reports_ends_the_replay_with_exit_1(tmp_path: Path) -> None:
    joint_recording(tmp_path / "in.mcap", 10)
    args = ["service", "player", str(tmp_path / "in.mcap"), "--pace", "ghost", "--wait-timeout",
            "0.5", "--wait-matched", "0", "--listen", endpoint(free_port())]
    with GraspstateProcess(args, tmp_path) as player:
        assert player.wait(60.0) == 1, player.logs()
    assert f"ghost (on {NS}/progress/ghost)" in player.stderr(), player.logs()


@pytest.mark.slow
def test_sigint_stops_a_paced_player_while_it_waits(tmp_path: Path) -> None:
    joint_recording(tmp_path / "in.mcap", 100)
    port = free_port()
    with fake_node(port, stop_after=3) as node, GraspstateProcess(
            ["service", "player", str(tmp_path / "in.mcap"), "--pace", "fake", "--pace-window",
             "0", "--connect", endpoint(port), "--wait-for", "fake"], tmp_path) as player:
        wait_until(lambda: node.handled >= 3 and len(node.arrivals) >= 4, 30.0,
                   "the node stalled", player)
        t0 = time.monotonic()
        player.send(signal.SIGINT)
        assert player.wait(10.0) == 0, player.logs()
        assert time.monotonic() - t0 < 2.0
    assert "(stopped)" in player.stderr()


@pytest.mark.slow
def test_receive_timing_replays_the_recorded_arrivals(tmp_path: Path) -> None:
    # Joint states every 10 ms, received on time but for one 400 ms hole after the 10th; a
    # feature set stamped 50 ms received 150 ms late.
    path = tmp_path / "live.mcap"
    with RecordingWriter(path) as w:
        for i in range(30):
            stamp = T0 + i * 10 * MS
            if i == 20:
                w.write(FEAT, m.example(m.FeatureSet, stamp_ns=T0 + 50 * MS),
                        receive_ns=T0 + 200 * MS + 400 * MS)
            w.write(JS, m.JointState(stamp_ns=stamp, seq=i, names=["a"], q_rad=[0.1]),
                    receive_ns=stamp + (400 * MS if i >= 10 else 0) + MS)

    def play(timing: str) -> list[tuple[float, str, int]]:
        port = free_port()
        arrivals: list[tuple[float, str, int]] = []

        def on_sample(sample: zenoh.Sample) -> None:
            arrivals.append((time.monotonic(), str(sample.key_expr),
                             read_stamp_ns(sample.payload.to_bytes())))

        with session_on(listen=[endpoint(port)]) as session:
            sub = session.declare_subscriber(f"{NS}/**", on_sample)
            with transport.declare_health(session, NS, "probe"), GraspstateProcess(
                    ["service", "player", str(path), "--timing", timing, "--connect",
                     endpoint(port), "--wait-for", "probe"], tmp_path, f"player_{timing}") as p:
                assert p.wait(60.0) == 0, p.logs()
            sub.undeclare()
        return arrivals

    sensor, receive = play("sensor"), play("receive")
    js_times = {name: [t for t, k, _ in arr if k == JS] for name, arr in
                (("sensor", sensor), ("receive", receive))}
    # At its stamp: after the joint states up to 50 ms (the one at 50 ms was written first);
    # at its arrival (600 ms): after the 20 joint states received before it.
    assert [k for _, k, _ in sensor].index(FEAT) == 6
    assert [k for _, k, _ in receive].index(FEAT) == 20
    gap_s = {name: t[10] - t[9] for name, t in js_times.items()}
    assert gap_s["sensor"] < 0.2 and 0.3 < gap_s["receive"] < 1.5, gap_s
    span_s = {name: t[-1] - t[0] for name, t in js_times.items()}
    assert 0.15 < span_s["sensor"] < 0.9 and 0.5 < span_s["receive"] < 2.0, span_s
