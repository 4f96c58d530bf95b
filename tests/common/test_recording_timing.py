"""Recordings with two times per message: sensor stamps (``publish_time``) and receive times
(``log_time``). The reader orders and filters by either; its callers mean the stamps.

Expected values come from mcap's own reader where they are about the file's fields.
"""

from __future__ import annotations

import random
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.writer import Writer

from graspstate.common import messages as m
from graspstate.common import recording
from graspstate.common.mcap_io import ChunkRef
from graspstate.common.recording import (
    TIMING_METADATA,
    RecordedMessage,
    RecordingReader,
    RecordingWriter,
)
from graspstate.common.schemas import schema_json

JS, FEAT = "graspstate/hand/joint_state", "graspstate/vision/features"
MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # receive times: a wall clock, ns since the epoch

Item = tuple[str, m.Message, int]  # key, message (its stamp), receive time


def live_session(n: int = 400) -> list[Item]:
    """Joint states at 1 kHz received 1-2 ms after their stamps, feature sets every 20 ms
    received 150 ms after theirs; in receive order (the order a recorder writes them)."""
    rng = random.Random(3)
    out: list[Item] = []
    for i in range(n):
        out.append((JS, m.example(m.JointState, stamp_ns=i * MS, seq=i),
                    T0 + i * MS + rng.randrange(MS, 2 * MS)))
        if i % 20 == 0:
            out.append((FEAT, m.example(m.FeatureSet, stamp_ns=i * MS, seq=i),
                        T0 + i * MS + 150 * MS))
    return sorted(out, key=lambda it: it[2])


def write_items(path: Path, items: Sequence[Item], chunk_size: int = 2048) -> Path:
    with RecordingWriter(path, chunk_size=chunk_size) as w:
        for key, msg, receive_ns in items:
            w.write_raw(key, m.encode(msg), msg.stamp_ns, receive_ns=receive_ns)
    return path


def by_stamp(items: Sequence[Item]) -> list[tuple[str, int, int]]:
    """(key, stamp, receive) in stamp order, equal stamps in write order."""
    return [(k, msg.stamp_ns, r) for k, msg, r in sorted(items, key=lambda it: it[1].stamp_ns)]


def by_receive(items: Sequence[Item]) -> list[tuple[str, int, int]]:
    return [(k, msg.stamp_ns, r) for k, msg, r in sorted(items, key=lambda it: it[2])]


def read(reader: RecordingReader, **kw: object) -> list[tuple[str, int, int]]:
    return [(r.key, r.stamp_ns, r.receive_ns) for r in reader.messages(**kw)]  # type: ignore[arg-type]


def test_the_file_has_receive_times_as_log_time_and_stamps_as_publish_time(
        tmp_path: Path) -> None:
    items = live_session(100)
    path = write_items(tmp_path / "live.mcap", items)
    with open(path, "rb") as f:
        reader = make_reader(f)
        got = [(ch.topic, msg.publish_time, msg.log_time)
               for _, ch, msg in reader.iter_messages(log_time_order=False)]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
        f.seek(0)
        library = make_reader(f).get_header().library
    assert got == [(k, msg.stamp_ns, r) for k, msg, r in items]  # write order = receive order
    assert meta[TIMING_METADATA] == {"log_time": "receive"}
    assert library.startswith("graspstate/2;")


def test_files_written_from_stamps_keep_log_time_equal_to_publish_time(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    with RecordingWriter(path) as w:
        w.write(JS, m.example(m.JointState, stamp_ns=5))
        w.write_raw(FEAT, m.encode(m.example(m.FeatureSet, stamp_ns=7)), 7)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert [(msg.log_time, msg.publish_time) for _, _, msg in reader.iter_messages()] == [
            (5, 5), (7, 7)]
        assert {md.name: md.metadata for md in reader.iter_metadata()} == {
            TIMING_METADATA: {"log_time": "stamp"}}
    back = RecordingReader(path)
    assert not back.has_receive_times()
    assert read(back) == read(back, timing="receive") == [(JS, 5, 5), (FEAT, 7, 7)]


def test_sensor_and_receive_order_of_a_live_recording(tmp_path: Path) -> None:
    items = live_session()
    assert by_stamp(items) != by_receive(items)
    path = write_items(tmp_path / "live.mcap", items)
    reader = RecordingReader(path)
    assert reader.has_receive_times()
    assert read(reader) == by_stamp(items)  # the default: sensor time
    assert read(reader, timing="sensor") == by_stamp(items)
    assert read(reader, timing="receive") == by_receive(items)
    recs = list(reader.messages(keys=[FEAT]))
    assert all(isinstance(r.message, m.FeatureSet) and r.message.stamp_ns == r.stamp_ns
               and r.receive_ns == r.log_time_ns == r.stamp_ns + T0 + 150 * MS for r in recs)


def test_filters_first_channels_and_span_follow_the_timing(tmp_path: Path) -> None:
    items = live_session()
    reader = RecordingReader(write_items(tmp_path / "live.mcap", items))
    t0, t1 = 100 * MS, 200 * MS
    assert read(reader, start_ns=t0, end_ns=t1) == [
        t for t in by_stamp(items) if t0 <= t[1] <= t1]
    r0, r1 = T0 + t0, T0 + t1
    assert read(reader, keys=[FEAT], start_ns=r0, end_ns=r1, timing="receive") == [
        t for t in by_receive(items) if t[0] == FEAT and r0 <= t[2] <= r1]
    # The first feature set by stamp is stamped 0; by arrival, too (each arrives 150 ms late).
    first = reader.first(FEAT)
    assert first is not None and first.stamp_ns == 0
    assert reader.first(FEAT, timing="receive") == first
    sensor = {c.key: c for c in reader.channels()}
    receive = {c.key: c for c in reader.channels(timing="receive")}
    for key in (JS, FEAT):
        stamps = [msg.stamp_ns for k, msg, _ in items if k == key]
        arrivals = [r for k, _, r in items if k == key]
        assert (sensor[key].count, sensor[key].first_ns, sensor[key].last_ns) == (
            len(stamps), min(stamps), max(stamps))
        assert (receive[key].count, receive[key].first_ns, receive[key].last_ns) == (
            len(arrivals), min(arrivals), max(arrivals))
    assert reader.span_ns() == (0, 399 * MS)
    assert reader.span_ns("receive") == (min(r for *_, r in items), max(r for *_, r in items))
    with pytest.raises(ValueError, match="timing"):
        reader.messages(timing="wall")  # type: ignore[arg-type]


def test_a_late_message_in_a_later_chunk_comes_out_at_its_stamp(tmp_path: Path) -> None:
    # One feature set stamped at the start arrives (and is written) after 30 chunks of joint
    # states: sensor order must still put it first, reading only a few chunks at a time.
    items: list[Item] = [(JS, m.example(m.JointState, stamp_ns=(i + 1) * MS, seq=i),
                          T0 + (i + 1) * MS) for i in range(600)]
    items.append((FEAT, m.example(m.FeatureSet, stamp_ns=0), T0 + 700 * MS))
    path = write_items(tmp_path / "late.mcap", items, chunk_size=1024)
    reader = RecordingReader(path)
    assert len(reader._chunks) > 30
    assert read(reader) == by_stamp(items) and read(reader)[0][0] == FEAT
    assert read(reader, timing="receive") == by_receive(items)

    loaded: list[int] = []
    chunk_messages = reader._chunk_messages

    def counting(f: IO[bytes], ref: ChunkRef) -> list[McapMessage]:
        loaded.append(ref.offset)
        return chunk_messages(f, ref)

    reader._chunk_messages = counting  # type: ignore[method-assign]
    stream = reader.messages(keys=[JS])
    next(stream)
    assert len(loaded) <= 2  # the merge reads chunks as their stamps come due, not all at once


def test_a_cut_short_live_recording_reads_in_stamp_order(tmp_path: Path) -> None:
    items = live_session()
    full = write_items(tmp_path / "full.mcap", items)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    reader = RecordingReader(cut)
    assert not reader.complete
    got = read(reader)
    assert 0 < len(got) < len(items)
    assert [t[1] for t in got] == sorted(t[1] for t in got)
    assert sorted(got) == sorted(read(reader, timing="receive"))
    assert reader.has_receive_times()


@pytest.mark.parametrize("library", ["other tool", "graspstate; mcap 1.0"])
def test_files_without_the_marker(tmp_path: Path, library: str) -> None:
    """Another writer's file is read from its message headers; a file of the earlier graspstate
    writer (no marker, library `graspstate`) had log_time = publish_time by construction."""
    path = tmp_path / "plain.mcap"
    stamps_and_logs = [(3, 30), (1, 40), (2, 20)] if library == "other tool" else [
        (1, 1), (3, 3), (2, 2)]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=64)
        w.start(library=library)
        schema = w.register_schema("JointState", "jsonschema", schema_json(m.JointState).encode())
        channel = w.register_channel(JS, "msgpack", schema)
        for i, (stamp, log) in enumerate(stamps_and_logs):
            w.add_message(channel, log_time=log, publish_time=stamp,
                          data=m.encode(m.example(m.JointState, stamp_ns=stamp, seq=i)))
        w.finish()
    reader = RecordingReader(path)
    assert [r.stamp_ns for r in reader.messages()] == [1, 2, 3]
    assert [r.receive_ns for r in reader.messages(timing="receive")] == sorted(
        log for _, log in stamps_and_logs)
    assert reader.has_receive_times() == (library == "other tool")
    assert reader._log_time == (None if library == "other tool" else "stamp")


def test_recorded_message_without_a_receive_time_reads_as_received_at_its_stamp() -> None:
    rec = RecordedMessage("k", 5, b"", None)
    assert (rec.receive_ns, rec.time_ns("sensor"), rec.time_ns("receive")) == (5, 5, 5)
    rec = RecordedMessage("k", 5, b"", None, 9)
    assert (rec.receive_ns, rec.time_ns(), rec.time_ns("receive")) == (9, 5, 9)


def test_writer_checks_receive_times(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r.mcap") as w:
        with pytest.raises(recording.RecordingError, match="receive_ns"):
            w.write(JS, m.example(m.JointState), receive_ns=-1)
        with pytest.raises(recording.RecordingError, match="receive_ns"):
            w.write_raw(JS, b"", 1, receive_ns=1 << 63)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([JS, FEAT]), st.integers(0, 40), st.integers(0, 40)),
                max_size=100),
       st.integers(200, 3000))
def test_any_two_times_read_back_sorted_and_stable(writes: list[tuple[str, int, int]],
                                                   chunk_size: int) -> None:
    def make(key: str, stamp_ns: int, seq: int) -> m.Message:
        if key == JS:
            return m.example(m.JointState, stamp_ns=stamp_ns, seq=seq)
        return m.example(m.FeatureSet, stamp_ns=stamp_ns, seq=seq)

    items: list[Item] = [(k, make(k, s * MS, i), r * MS) for i, (k, s, r) in enumerate(writes)]
    with tempfile.TemporaryDirectory() as tmp:
        reader = RecordingReader(write_items(Path(tmp) / "r.mcap", items, chunk_size))
        assert read(reader) == by_stamp(items)
        assert read(reader, timing="receive") == by_receive(items)
