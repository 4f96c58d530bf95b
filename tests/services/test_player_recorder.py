"""Player and recorder: their pure cores, then both as real processes over Zenoh on loopback."""

from __future__ import annotations

import json
import signal
import socket
import threading
import time
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import msgspec
import pytest
import zenoh
from mcap.reader import make_reader

from graspstate.cli.service import build_service_parser
from graspstate.common import messages as m
from graspstate.common import transport
from graspstate.common.recording import RecordedMessage, RecordingReader, RecordingWriter
from graspstate.services.player.core import replay_key, schedule, select_keys
from graspstate.services.recorder.core import SampleRecorder, check_payload, read_stamp_ns
from tests.helpers import GraspstateProcess, endpoint, free_port, wait_for_service, wait_until
from tests.helpers import zenoh_session as session_on

NS = "graspstate"
NOTE_KEY = f"{NS}/debug/note"  # a key without a message type: any map with stamp_ns goes
T0_NS = 1_700_000_000_000_000_000
NAMES = [f"j{i}" for i in range(16)]
POSE = m.Pose(p_m=[0.01, 0.02, 0.1], quat_wxyz=[1.0, 0.0, 0.0, 0.0])


def make_recording(path: Path, duration_s: float = 1.0) -> list[tuple[str, int, bytes]]:
    """JointState 200 Hz, GroundTruth 100 Hz, CameraInfo and a small Image 10 Hz, a note 5 Hz;
    returns ``(key, stamp_ns, payload)`` in the order the reader gives them back."""
    with RecordingWriter(path, chunk_size=8192) as w:
        for i in range(int(duration_s * 200)):
            stamp = T0_NS + i * 5_000_000
            q = [0.01 * i + 0.001 * j for j in range(16)]
            w.write(f"{NS}/hand/joint_state", m.JointState(
                stamp_ns=stamp, seq=i, names=NAMES, q_rad=q, tau_Nm=[0.1] * 16))
            if i % 2 == 0:
                w.write(f"truth/{NS}/ground_truth", m.GroundTruth(
                    stamp_ns=stamp, seq=i // 2, X_PO=POSE, q_true_rad=q, bias_rad=[0.0] * 16))
            if i % 20 == 0:
                w.write(f"{NS}/camera/info", m.CameraInfo(
                    stamp_ns=stamp, seq=i // 20, width=64, height=48,
                    K=[50.0, 0, 32, 0, 50.0, 24, 0, 0, 1], X_PC=POSE))
                w.write(f"{NS}/camera/image", m.Image(
                    stamp_ns=stamp + 1, seq=i // 20, width=64, height=48, encoding="mono8",
                    data=bytes((i + k) % 256 for k in range(64 * 48))))
            if i % 40 == 0:
                w.write_raw(NOTE_KEY, msgspec.msgpack.encode({"stamp_ns": stamp, "text": "hi"}),
                            stamp)
    return triples(RecordingReader(path).messages(decode=False))


def triples(recs: Iterable[RecordedMessage]) -> list[tuple[str, int, bytes]]:
    return [(r.key, r.stamp_ns, r.data) for r in recs]


def per_key(items: list[tuple[str, int, bytes]]) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    for k, stamp, data in items:
        out[k].append((stamp, data))
    return dict(out)


def recorder_stats(session: zenoh.Session) -> dict | None:
    for reply in session.get(f"{NS}/recorder/stats", timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_string())
    return None


def processed(session: zenoh.Session) -> int:
    """Payloads the recorder has checked so far (written + invalid), -1 if it did not answer."""
    stats = recorder_stats(session)
    if stats is None:
        return -1
    return sum(stats["written"].values()) + sum(stats["invalid"].values())


# ------------------------------------------------------------------------------ pure cores
def play_all(tmp_path: Path, port: int, session: zenoh.Session, recorder: GraspstateProcess,
             count: int, extra: tuple[str, ...] = ("--with-ground-truth",)) -> None:
    """Play ``tmp_path/in.mcap`` as fast as possible into the running recorder on ``port`` and
    wait until the recorder has handled all ``count`` messages."""
    with GraspstateProcess(["service", "player", str(tmp_path / "in.mcap"), "--speed", "0",
                            "--connect", endpoint(port), "--wait-for", "recorder", *extra],
                           tmp_path) as player:
        assert player.wait(60.0) == 0, player.logs()
    wait_until(lambda: processed(session) == count, 30.0, "recorder caught up", recorder)


def rec(key: str, stamp_ns: int) -> RecordedMessage:
    return RecordedMessage(key, stamp_ns, key.encode(), None)


def test_schedule_scales_recorded_time_by_speed() -> None:
    recs = [rec("a", 10_000_000_000), rec("b", 10_500_000_000), rec("a", 12_000_000_000)]
    assert [p.offset_s for p in schedule(recs, 1.0)] == pytest.approx([0.0, 0.5, 2.0])
    assert [p.offset_s for p in schedule(recs, 2.0)] == pytest.approx([0.0, 0.25, 1.0])
    assert [p.offset_s for p in schedule(recs, 0.0)] == [0.0, 0.0, 0.0]
    assert [(p.key, p.data) for p in schedule(recs, 1.0)] == [(r.key, r.data) for r in recs]
    backwards = [rec("a", 2_000_000_000), rec("b", 1_000_000_000)]
    assert [p.offset_s for p in schedule(backwards, 1.0)] == [0.0, 0.0]
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="speed"):
            list(schedule(recs, bad))


def test_replay_keys_move_known_keys_to_the_namespace() -> None:
    assert replay_key("graspstate/hand/joint_state", "lab") == "lab/hand/joint_state"
    assert replay_key("hand/joint_state", "graspstate") == "graspstate/hand/joint_state"
    assert replay_key("graspstate/debug/note", "lab") == "graspstate/debug/note"
    assert replay_key("truth/graspstate/ground_truth", "lab") == "truth/lab/ground_truth"
    truth = "truth/graspstate/ground_truth"
    avail = ["graspstate/camera/info", "graspstate/hand/joint_state", truth]
    # Truth is played only when asked for, and never under the namespace.
    assert select_keys(avail, None, NS) == avail[:2]
    assert select_keys(avail, None, NS, with_ground_truth=True) == avail
    assert select_keys(avail, ["ground_truth", "graspstate/camera/info"], NS,
                       with_ground_truth=True) == ["graspstate/camera/info", truth]
    with pytest.raises(ValueError, match="--with-ground-truth"):
        select_keys(avail, ["ground_truth"], NS)
    with pytest.raises(ValueError, match="camera/image"):
        select_keys(avail, ["camera/image"], NS)
    # A recorded session's own service reports are played only when named.
    nodes = ["graspstate/progress/fusion", "graspstate/status/fusion"]
    assert select_keys(avail + nodes, None, NS) == avail[:2]
    assert select_keys(avail + nodes, ["progress/fusion"], NS) == nodes[:1]


def test_payload_checks_use_the_key_type_or_a_stamp() -> None:
    js = m.JointState(stamp_ns=42, names=["a"], q_rad=[0.5])
    assert check_payload(f"{NS}/hand/joint_state", m.encode(js)) == (42, m.JointState)
    assert read_stamp_ns(m.encode(js)) == 42
    assert check_payload(NOTE_KEY, msgspec.msgpack.encode({"stamp_ns": 7, "x": [1]})) == (7, None)
    wrong_len = msgspec.msgpack.encode({"type": "JointState", "stamp_ns": 1, "names": ["a"],
                                        "q_rad": [0.1, 0.2]})
    for key, data in [(f"{NS}/hand/joint_state", b"\xc1"),  # not msgpack
                      (f"{NS}/hand/joint_state", wrong_len),  # a JointState of the wrong shape
                      (f"{NS}/hand/joint_state", m.encode(m.CameraInfo(  # another type
                          stamp_ns=1, width=1, height=1, K=[0.0] * 9, X_PC=POSE))),
                      (NOTE_KEY, msgspec.msgpack.encode([1, 2])),  # not a map
                      (NOTE_KEY, msgspec.msgpack.encode({"stamp_ns": "soon"})),
                      (NOTE_KEY, msgspec.msgpack.encode({"stamp_ns": 1 << 63}))]:
        with pytest.raises(m.MessageError):
            check_payload(key, data)


def test_sample_recorder_writes_good_payloads_and_counts_bad_ones(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    good = [m.encode(m.JointState(stamp_ns=100 + i, seq=i, names=["a"], q_rad=[0.1 * i]))
            for i in range(50)]
    recorder = SampleRecorder(RecordingWriter(path))

    def submit_all(part: list[bytes]) -> None:
        for d in part:
            recorder.submit(f"{NS}/hand/joint_state", d)

    # submit from several threads
    threads = [threading.Thread(target=submit_all, args=(part,))
               for part in (good[::2], good[1::2])]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    recorder.submit(f"{NS}/hand/joint_state", b"junk")
    recorder.submit(NOTE_KEY, b"junk")
    stats = recorder.close()
    recorder.submit(NOTE_KEY, good[0])  # after close: dropped, not written
    assert stats.written == {f"{NS}/hand/joint_state": 50}
    assert stats.invalid == {f"{NS}/hand/joint_state": 1, NOTE_KEY: 1}
    assert recorder.stats().dropped == 1
    back = RecordingReader(path)
    assert back.complete
    assert [r.data for r in back.messages(decode=False)] == good  # stamp order = seq order


def test_sample_recorder_writes_the_receive_time_as_log_time(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    recorder = SampleRecorder(RecordingWriter(path))
    for i, receive_ns in enumerate([T0_NS + 30, T0_NS + 10, T0_NS + 20]):
        recorder.submit(f"{NS}/hand/joint_state", m.encode(m.JointState(
            stamp_ns=100 + i, seq=i, names=["a"], q_rad=[0.0])), receive_ns)
    before = time.time_ns()
    recorder.submit(NOTE_KEY, msgspec.msgpack.encode({"stamp_ns": 7}))  # now, by default
    recorder.close()
    back = RecordingReader(path)
    assert [(r.stamp_ns, r.receive_ns) for r in back.messages(keys=["hand/joint_state"])] == [
        (100, T0_NS + 30), (101, T0_NS + 10), (102, T0_NS + 20)]
    assert [r.stamp_ns for r in back.messages(timing="receive", keys=["hand/joint_state"])] == [
        101, 102, 100]
    note = next(back.messages(keys=[NOTE_KEY]))
    assert note.stamp_ns == 7 and before <= note.receive_ns <= time.time_ns()


# --------------------------------------------------------------------------- the CLI shell
def test_service_help_lists_services_and_transport_flags(tmp_path: Path) -> None:
    with GraspstateProcess(["service", "--help"], tmp_path, "help") as p:
        assert p.wait(60.0) == 0, p.logs()
        assert "player" in p.stdout() and "recorder" in p.stdout()
    with GraspstateProcess(["service", "player", "--help"], tmp_path, "player_help") as p:
        assert p.wait(60.0) == 0, p.logs()
        for flag in ("--speed", "--keys", "--loop", "--connect", "--listen", "--cfg",
                     "--namespace", "--mode"):
            assert flag in p.stdout(), p.logs()


def test_service_parser_checks_a_services_arguments_in_process() -> None:
    args = build_service_parser("player").parse_args(
        ["r.mcap", "--speed", "2", "--connect", "tcp/127.0.0.1:7447"])
    assert (args.recording, args.speed, args.connect, args.namespace) == (
        "r.mcap", 2.0, ["tcp/127.0.0.1:7447"], NS)
    with pytest.raises(SystemExit):
        build_service_parser("recorder").parse_args(["out.mcap", "--speed", "2"])


def test_bad_transport_flags_exit_2_naming_them(tmp_path: Path) -> None:
    args = ["service", "recorder", str(tmp_path / "out.mcap"), "--cfg", "no/such/key:1"]
    with GraspstateProcess(args, tmp_path) as p:
        assert p.wait(60.0) == 2, p.logs()
        assert "no/such/key" in p.stderr()
    assert not (tmp_path / "out.mcap").exists()  # nothing started


def test_recorder_on_a_port_in_use_exits_2_and_keeps_its_output(tmp_path: Path) -> None:
    """The session opens before OUT is replaced: a taken listen port is one log line, exit 2."""
    out = tmp_path / "out.mcap"
    make_recording(out, 0.1)
    before = out.read_bytes()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ep = endpoint(taken.getsockname()[1])
        with GraspstateProcess(["service", "recorder", str(out), "--listen", ep],
                               tmp_path) as p:
            assert p.wait(60.0) == 2, p.logs()
    err = p.stderr()
    assert "Traceback" not in err and [ep in line for line in err.splitlines()] == [True], err
    assert out.read_bytes() == before


def test_player_rejects_a_key_the_recording_lacks(tmp_path: Path) -> None:
    make_recording(tmp_path / "in.mcap", 0.1)
    args = ["service", "player", str(tmp_path / "in.mcap"), "--keys", "camera/depth"]
    with GraspstateProcess(args, tmp_path) as p:
        assert p.wait(60.0) == 2, p.logs()
        assert "camera/depth" in p.stderr()


def test_player_exits_1_when_an_awaited_service_is_absent(tmp_path: Path) -> None:
    make_recording(tmp_path / "in.mcap", 0.1)
    args = ["service", "player", str(tmp_path / "in.mcap"), "--wait-for", "fusion",
            "--wait-timeout", "0.5", "--listen", endpoint(free_port())]
    with GraspstateProcess(args, tmp_path) as p:
        assert p.wait(60.0) == 1, p.logs()
        assert f"{NS}/health/fusion" in p.stderr()


# ---------------------------------------------------------------------- real processes
@pytest.mark.slow
def test_player_to_recorder_keeps_every_message(tmp_path: Path) -> None:
    original = make_recording(tmp_path / "in.mcap")
    assert len(original) == 325 and len({k for k, _, _ in original}) == 5
    port = free_port()
    out = tmp_path / "out.mcap"
    with GraspstateProcess(["service", "recorder", str(out), "--listen", endpoint(port),
                            "--with-ground-truth"],
                           tmp_path) as recorder, session_on(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", recorder)
        play_all(tmp_path, port, session, recorder, len(original))
        assert recorder.stop() == 0, recorder.logs()
    assert "skipped 0 invalid" in recorder.stderr()
    back = RecordingReader(out)
    assert back.complete
    assert per_key(triples(back.messages(decode=False))) == per_key(original)
    # Same channels and types as the original (schemas come from the key, not the payload).
    assert [(c.key, c.type_name, c.count) for c in back.channels()] == [
        (c.key, c.type_name, c.count) for c in RecordingReader(tmp_path / "in.mcap").channels()]


@pytest.mark.slow
def test_recorder_writes_receive_times_as_log_time_and_stamps_as_publish_time(
        tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "out.mcap"
    js_key = f"{NS}/hand/joint_state"
    stamps = [1_000 + 7 * i for i in range(20)]  # far from the wall clock, on purpose
    with GraspstateProcess(["service", "recorder", str(out), "--listen", endpoint(port)],
                           tmp_path) as recorder, session_on(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", recorder)
        pub = transport.declare_publisher(session, js_key, block=True)
        sent = []
        for i, stamp in enumerate(stamps):
            sent.append(time.time_ns())
            pub.put(m.encode(m.JointState(stamp_ns=stamp, seq=i, names=["a"], q_rad=[0.1])))
            time.sleep(0.01)
        wait_until(lambda: processed(session) == len(stamps), 30.0, "recorder caught up",
                   recorder)
        done = time.time_ns()
        assert recorder.stop() == 0, recorder.logs()
    with open(out, "rb") as f:  # the raw file, read by mcap itself
        got = [(msg.publish_time, msg.log_time) for _, _, msg in
               make_reader(f).iter_messages(log_time_order=False)]
    assert [p for p, _ in got] == stamps
    logs = [t for _, t in got]
    assert logs == sorted(logs)
    for i, t in enumerate(logs):  # received after it was sent, before the recorder caught up
        assert sent[i] <= t <= done, (i, sent[i], t, done)
    assert (logs[-1] - logs[0]) * 1e-9 > 0.1  # the real 10 ms gaps, not the 7 ns stamps
    back = RecordingReader(out)
    assert back.has_receive_times()
    assert [r.stamp_ns for r in back.messages()] == stamps
    assert [r.receive_ns for r in back.messages(timing="receive")] == logs


@pytest.mark.slow
def test_player_keeps_the_recorded_timing_at_speed_1(tmp_path: Path) -> None:
    original = make_recording(tmp_path / "in.mcap", duration_s=1.0)
    port = free_port()
    arrivals: list[tuple[float, int]] = []  # (monotonic s, stamp_ns)

    def on_sample(sample: zenoh.Sample) -> None:
        arrivals.append((time.monotonic(), read_stamp_ns(sample.payload.to_bytes())))

    with session_on(listen=[endpoint(port)]) as session:
        sub = session.declare_subscriber(f"{NS}/hand/joint_state", on_sample)
        with transport.declare_health(session, NS, "timing_probe"), GraspstateProcess(
                ["service", "player", str(tmp_path / "in.mcap"), "--speed", "1",
                 "--keys", "hand/joint_state", "--connect", endpoint(port),
                 "--wait-for", "timing_probe"], tmp_path) as player:
            assert player.wait(60.0) == 0, player.logs()
        sub.undeclare()
    expected = [s for k, s, _ in original if k.endswith("hand/joint_state")]
    assert [s for _, s in arrivals] == expected
    # Coarse pacing only (a loaded 2-core machine must not flake): catches no pacing (speed 0)
    # or a clock off by a large factor; jitter is not asserted (graspstate bench measures it).
    span_s = arrivals[-1][0] - arrivals[0][0]
    recorded_s = (expected[-1] - expected[0]) * 1e-9
    assert 0.5 * recorded_s < span_s < 3.0 * recorded_s, (span_s, recorded_s)


@pytest.mark.slow
def test_a_killed_recorder_leaves_its_flushed_chunks_readable(tmp_path: Path) -> None:
    original = make_recording(tmp_path / "in.mcap")
    chunk = 4096
    port = free_port()
    out = tmp_path / "out.mcap"
    args = ["service", "recorder", str(out), "--listen", endpoint(port), "--chunk-size",
            str(chunk), "--with-ground-truth"]
    with GraspstateProcess(args, tmp_path) as recorder, \
            session_on(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", recorder)
        play_all(tmp_path, port, session, recorder, len(original))
        recorder.send(signal.SIGKILL)
        assert recorder.wait(10.0) == -signal.SIGKILL
    back = RecordingReader(out)
    assert not back.complete  # no summary: recovered by a scan
    got = triples(back.messages(decode=True))  # decodes too: every recovered message is whole
    # Per key, arrival order is play order, so what survives of each key is a prefix of it (the
    # truth keys come through a second subscriber, whose samples may interleave differently with
    # the others'); what is lost is at most the one chunk that was still open.
    # (Nothing lost is possible too: the kill may come right after a chunk was flushed.)
    assert 0 < len(got) <= len(original)
    got_by_key, original_by_key = per_key(got), per_key(original)
    for key, items in got_by_key.items():
        assert items == original_by_key[key][:len(items)], key
    lost = [d for k, items in original_by_key.items()
            for _, d in items[len(got_by_key.get(k, [])):]]
    assert sum(len(d) for d in lost) < chunk


@pytest.mark.slow
def test_malformed_payloads_are_counted_and_skipped(tmp_path: Path) -> None:
    port = free_port()
    out = tmp_path / "out.mcap"
    js_key = f"{NS}/hand/joint_state"
    good = [m.encode(m.JointState(stamp_ns=T0_NS + i, seq=i, names=["a"], q_rad=[0.1]))
            for i in range(3)]
    bad_js = [b"\xc1\xc1", msgspec.msgpack.encode({"type": "JointState", "stamp_ns": 5,
                                                   "names": ["a"], "q_rad": [float("nan")]})]
    with GraspstateProcess(["service", "recorder", str(out), "--listen", endpoint(port)],
                           tmp_path) as recorder, session_on(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", recorder)
        js = transport.declare_publisher(session, js_key, block=True)
        note = transport.declare_publisher(session, NOTE_KEY, block=True)
        for data in bad_js:
            js.put(data)
        note.put(msgspec.msgpack.encode("not a map"))
        for data in good:
            js.put(data)
        note.put(msgspec.msgpack.encode({"stamp_ns": T0_NS, "text": "ok"}))
        js.put(bad_js[0])
        wait_until(lambda: processed(session) == 8, 30.0, "recorder processed 8", recorder)
        stats = recorder_stats(session)
        assert stats == {"written": {js_key: 3, NOTE_KEY: 1},
                         "invalid": {js_key: 3, NOTE_KEY: 1}, "dropped": 0}
        assert recorder.running()
        assert recorder.stop() == 0, recorder.logs()
    log = recorder.stderr()
    assert log.count(f"{js_key}: invalid payload") == 1  # logged once per key, then counted
    assert log.count(f"{NOTE_KEY}: invalid payload") == 1
    assert f"skipped 4 invalid ({NOTE_KEY}: 1, {js_key}: 3)" in log
    back = per_key(triples(RecordingReader(out).messages(decode=False)))
    assert [d for _, d in back[js_key]] == good
    assert len(back[NOTE_KEY]) == 1


@pytest.mark.slow
def test_a_looping_player_replays_until_sigterm(tmp_path: Path) -> None:
    original = make_recording(tmp_path / "in.mcap", duration_s=0.1)  # 20 joint states, 0.1 s
    port = free_port()
    received: list[bytes] = []
    with session_on(listen=[endpoint(port)]) as session:
        sub = session.declare_subscriber(
            f"{NS}/hand/joint_state", lambda s: received.append(s.payload.to_bytes()))
        with transport.declare_health(session, NS, "loop_probe"), GraspstateProcess(
                ["service", "player", str(tmp_path / "in.mcap"), "--speed", "4", "--loop",
                 "--keys", "hand/joint_state", "--connect", endpoint(port),
                 "--wait-for", "loop_probe"], tmp_path) as player:
            wait_until(lambda: len(received) >= 3 * 20, 30.0, "three passes", player)
            t0 = time.monotonic()
            player.send(signal.SIGTERM)
            assert player.wait(10.0) == 0, player.logs()
            assert time.monotonic() - t0 < 2.0, player.logs()
        sub.undeclare()
    one_pass = [d for k, _, d in original if k.endswith("hand/joint_state")]
    assert received[:3 * 20] == one_pass * 3  # each pass is the whole recording, in order
    assert "(stopped)" in player.stderr()


@pytest.mark.slow
def test_recorder_keys_limit_what_is_recorded(tmp_path: Path) -> None:
    original = make_recording(tmp_path / "in.mcap", duration_s=0.2)
    wanted = [t for t in original if t[0].endswith(("hand/joint_state", "camera/info"))]
    port = free_port()
    out = tmp_path / "out.mcap"
    with GraspstateProcess(["service", "recorder", str(out), "--listen", endpoint(port),
                            "--keys", "hand/**,graspstate/camera/info"], tmp_path) as recorder, \
            session_on(connect=[endpoint(port)]) as session:
        wait_for_service(session, "recorder", recorder)
        with GraspstateProcess(["service", "player", str(tmp_path / "in.mcap"), "--speed", "0",
                                "--connect", endpoint(port), "--wait-for", "recorder",
                                "--wait-matched", "0"], tmp_path) as player:
            assert player.wait(60.0) == 0, player.logs()
        wait_until(lambda: processed(session) == len(wanted), 30.0, "recorder caught up",
                   recorder)
        assert recorder.stop() == 0, recorder.logs()
    assert per_key(triples(RecordingReader(out).messages(decode=False))) == per_key(wanted)


def test_ground_truth_stays_off_the_namespace(tmp_path: Path) -> None:
    # The player publishes truth only when asked, and then on truth/NS/..., which a recorder (or
    # an estimator) subscribed to NS/** never receives.
    original = make_recording(tmp_path / "in.mcap", duration_s=0.2)
    estimator_side = [t for t in original if not t[0].startswith("truth/")]
    assert len(estimator_side) < len(original)
    for flag in ((), ("--with-ground-truth",)):
        port = free_port()
        out = tmp_path / f"out{len(flag)}.mcap"
        with GraspstateProcess(["service", "recorder", str(out), "--listen", endpoint(port)],
                               tmp_path) as recorder, \
                session_on(connect=[endpoint(port)]) as session:
            wait_for_service(session, "recorder", recorder)
            play_all(tmp_path, port, session, recorder, len(estimator_side), extra=flag)
            assert recorder.stop() == 0, recorder.logs()
        assert per_key(triples(RecordingReader(out).messages(decode=False))) == per_key(
            estimator_side)
