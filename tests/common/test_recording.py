"""MCAP recordings on real files: layout, round trip, filters, truncation, crashes, corruption.

Expected values come from mcap's own reader where they depend on the file's layout (which chunk
holds what), so the recovery code is checked against an independent reading of the same file.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TypedDict, Unpack

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from graspstate.common import messages as m
from graspstate.common.recording import (
    RecordedMessageError,
    RecordingError,
    RecordingReader,
    RecordingWriter,
)
from graspstate.common.schemas import schema_json

JS, EST, GT, SCENE = ("graspstate/hand/joint_state", "graspstate/fusion/estimate",
                      "truth/graspstate/ground_truth", "graspstate/scene/init")
MS = 1_000_000


def session(n: int = 300, shuffle: bool = True) -> list[tuple[str, m.Message]]:
    """A scene init, then joint states at 1 kHz with estimates and ground truth at 500 Hz; the
    estimates arrive up to 5 ms late (so the write order is not the time order)."""
    out: list[tuple[str, m.Message]] = [(SCENE, m.example(m.SceneInit, stamp_ns=0))]
    for i in range(n):
        out.append((JS, m.example(m.JointState, stamp_ns=10 * MS + i * MS, seq=i)))
        if i % 2 == 0:
            out.append((GT, m.example(m.GroundTruth, stamp_ns=10 * MS + i * MS, seq=i)))
            late = (i - 5 if shuffle else i) * MS
            out.append((EST, m.example(m.GraspEstimate, stamp_ns=10 * MS + max(late, 0), seq=i)))
    return out


class WriterOptions(TypedDict, total=False):
    """The keyword arguments of :class:`RecordingWriter`."""

    chunk_size: int
    compression: str
    flush_every_chunk: bool
    fsync: bool


class ReadFilters(TypedDict, total=False):
    """The keyword arguments of :meth:`RecordingReader.messages`."""

    keys: Iterable[str] | None
    start_ns: int | None
    end_ns: int | None
    decode: bool


def write(path: Path, items: Sequence[tuple[str, m.Message]],
          **kw: Unpack[WriterOptions]) -> Path:
    with RecordingWriter(path, **kw) as w:
        for key, msg in items:
            w.write(key, msg)
    return path


def time_order(items: Sequence[tuple[str, m.Message]]) -> list[tuple[str, m.Message]]:
    return sorted(items, key=lambda kv: kv[1].stamp_ns)  # stable: equal stamps in write order


def read_all(path: Path, **kw: Unpack[ReadFilters]) -> list[tuple[str, m.Message | None]]:
    return [(r.key, r.message) for r in RecordingReader(path).messages(**kw)]


def chunk_layout(path: Path) -> list[tuple[int, int, int]]:
    """(start offset, end offset, message count) of every chunk, read with mcap's own reader."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            n = sum(isinstance(r, McapMessage) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, n))
    return out


# -- layout and round trip -----------------------------------------------------------------------


def test_file_layout_follows_the_spec(tmp_path: Path) -> None:
    items = session(50)
    path = write(tmp_path / "r.mcap", items, chunk_size=2048)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.topic for c in summary.channels.values()} == {JS, EST, GT, SCENE}
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            kind = m.type_for_key(ch.topic)
            assert ch.message_encoding == "msgpack"
            assert (schema.name, schema.encoding) == (kind.__name__, "jsonschema")
            assert schema.data.decode() == schema_json(kind)
        assert len(summary.schemas) == 4 and len(summary.chunk_indexes) > 3
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        stamps = []
        for _, ch, msg in reader.iter_messages(log_time_order=False):
            decoded = m.decode(m.type_for_key(ch.topic), msg.data)
            assert msg.log_time == msg.publish_time == decoded.stamp_ns
            stamps.append(msg.log_time)
    assert stamps == [msg.stamp_ns for _, msg in items]  # the file keeps the write order


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_in_time_order(tmp_path: Path, compression: str) -> None:
    items = session(200)
    assert items != time_order(items)
    path = write(tmp_path / "r.mcap", items, chunk_size=4096, compression=compression)
    reader = RecordingReader(path)
    assert reader.complete
    assert read_all(path) == time_order(items)
    assert [r.stamp_ns for r in reader.messages()] == sorted(msg.stamp_ns for _, msg in items)


def test_equal_stamps_come_back_in_write_order_across_chunks(tmp_path: Path) -> None:
    items = [(key, m.example(m.JointState if key == JS else m.GroundTruth, stamp_ns=t, seq=i))
             for i in range(400) for t in [i // 50 * MS] for key in (JS, GT)]
    random.Random(1).shuffle(items)
    path = write(tmp_path / "r.mcap", items, chunk_size=1024)
    assert len(chunk_layout(path)) > 10
    assert read_all(path) == time_order(items)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([JS, GT]), st.integers(0, 50)), max_size=120),
       st.integers(200, 3000))
def test_any_write_order_reads_back_sorted_and_stable(writes: list[tuple[str, int]],
                                                      chunk_size: int) -> None:
    items = [(k, m.example(m.JointState if k == JS else m.GroundTruth, stamp_ns=t * MS, seq=i))
             for i, (k, t) in enumerate(writes)]
    with tempfile.TemporaryDirectory() as tmp:
        path = write(Path(tmp) / "r.mcap", items, chunk_size=chunk_size)
        assert read_all(path) == time_order(items)


def test_channels_count_and_span(tmp_path: Path) -> None:
    items = session(300)
    chans = {c.key: c for c in RecordingReader(write(tmp_path / "r.mcap", items)).channels()}
    assert list(chans) == sorted(chans)
    for key in (JS, EST, GT, SCENE):
        stamps = [msg.stamp_ns for k, msg in items if k == key]
        c = chans[key]
        assert (c.count, c.first_ns, c.last_ns) == (len(stamps), min(stamps), max(stamps))
        assert c.type_name == m.type_for_key(key).__name__
    assert chans[JS].rate_hz == pytest.approx(1000.0)
    assert chans[GT].rate_hz == pytest.approx(500.0)
    assert chans[SCENE].rate_hz == 0.0
    assert RecordingReader(tmp_path / "r.mcap").span_ns() == (0, 10 * MS + 299 * MS)


def test_key_and_time_filters(tmp_path: Path) -> None:
    items = session(200)
    path = write(tmp_path / "r.mcap", items, chunk_size=2048)
    expect = time_order(items)
    assert read_all(path, keys=[JS]) == [kv for kv in expect if kv[0] == JS]
    assert read_all(path, keys=["hand/joint_state", "/ground_truth"]) == [
        kv for kv in expect if kv[0] in (JS, GT)]
    assert read_all(path, keys=["joint_state"]) == [kv for kv in expect if kv[0] == JS]
    assert read_all(path, keys=["nothing/here"]) == []
    assert read_all(path, keys=["int_state"]) == []  # a suffix is whole segments
    t0, t1 = 50 * MS, 80 * MS  # both bounds inclusive
    assert read_all(path, start_ns=t0, end_ns=t1) == [
        kv for kv in expect if t0 <= kv[1].stamp_ns <= t1]
    assert read_all(path, keys=[EST], start_ns=t0) == [
        kv for kv in expect if kv[0] == EST and kv[1].stamp_ns >= t0]
    assert read_all(path, end_ns=-1) == []
    with pytest.raises(ValueError):
        read_all(path, start_ns=t1, end_ns=t0)


def test_first_and_undecoded_reads(tmp_path: Path) -> None:
    items = session(20)
    reader = RecordingReader(write(tmp_path / "r.mcap", items))
    assert reader.first("scene/init") == items[0][1]
    assert reader.first(JS) == items[1][1]
    assert reader.first("camera/image") is None
    raw = list(reader.messages(keys=[JS], decode=False))
    assert all(r.message is None for r in raw)
    assert [r.data for r in raw] == [m.encode(msg) for k, msg in items if k == JS]


def test_write_raw_keeps_payloads_and_untyped_keys(tmp_path: Path) -> None:
    js = m.example(m.JointState, stamp_ns=5)
    with RecordingWriter(tmp_path / "r.mcap") as w:
        w.write_raw(JS, m.encode(js), 5)
        w.write_raw("graspstate/eval/joints/fusion/estimate",
                    m.encode(m.example(m.GraspEstimate, stamp_ns=6)), 6)
        w.write_raw("graspstate/custom/thing", b"\x81\xa8stamp_ns\x07", 7)
        w.write(JS, m.example(m.JointState, stamp_ns=8))  # the same channel as write_raw's
    reader = RecordingReader(tmp_path / "r.mcap")
    types = {c.key: (c.type_name, c.count) for c in reader.channels()}
    assert types == {JS: ("JointState", 2), "graspstate/custom/thing": ("", 1),
                     "graspstate/eval/joints/fusion/estimate": ("GraspEstimate", 1)}
    recs = list(reader.messages())
    assert [r.stamp_ns for r in recs] == [5, 6, 7, 8]
    assert recs[0].message == js and recs[0].data == m.encode(js)
    assert isinstance(recs[1].message, m.GraspEstimate)
    assert recs[2].message is None and recs[2].data == b"\x81\xa8stamp_ns\x07"


def test_writer_rejects_misuse(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "r.mcap") as w:
        w.write(JS, m.example(m.JointState))
        with pytest.raises(RecordingError, match="JointState"):
            w.write(JS, m.example(m.GroundTruth))  # another type on a key
        with pytest.raises(m.MessageError, match="fusion/estimate"):
            w.write(EST, m.example(m.GroundTruth))  # not the key's type
        with pytest.raises(RecordingError, match="stamp_ns"):
            w.write_raw(JS, b"", -1)
        with pytest.raises(RecordingError, match="stamp_ns"):
            w.write_raw(JS, b"", True)
        with pytest.raises(RecordingError, match="not a Message"):
            w.write(JS, {"stamp_ns": 1})  # type: ignore[arg-type]
        with pytest.raises(RecordingError, match="message type"):
            w.write_raw(JS, b"", 1, kind=m.Pose)  # type: ignore[arg-type]
    with pytest.raises(RecordingError, match="after close"):
        w.write(JS, m.example(m.JointState))
    w.close()  # idempotent
    assert [c.count for c in RecordingReader(tmp_path / "r.mcap").channels()] == [1]
    with pytest.raises(RecordingError, match="compression"):
        RecordingWriter(tmp_path / "x.mcap", compression="gzip")
    with pytest.raises(RecordingError, match="cannot create"):
        RecordingWriter(tmp_path / "missing" / "x.mcap")


def test_unchunked_file_without_summary_is_read_by_a_scan(tmp_path: Path) -> None:
    items = [(JS, m.example(m.JointState, stamp_ns=t, seq=i)) for i, t in enumerate([3, 1, 2])]
    path = tmp_path / "plain.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False, repeat_channels=False, repeat_schemas=False)
        w.start()
        schema = w.register_schema("JointState", "jsonschema", schema_json(m.JointState).encode())
        channel = w.register_channel(JS, "msgpack", schema)
        for _, msg in items:
            w.add_message(channel, log_time=msg.stamp_ns, data=m.encode(msg),
                          publish_time=msg.stamp_ns)
        w.finish()
    reader = RecordingReader(path)
    assert reader.complete
    assert read_all(path) == time_order(items)
    assert [(c.key, c.count, c.first_ns, c.last_ns) for c in reader.channels()] == [(JS, 3, 1, 3)]


# -- cut short, killed, corrupt ------------------------------------------------------------------


def key_seq(key: str, msg: m.Message | None) -> tuple[str, int]:
    assert msg is not None
    return key, msg.seq


def stamp_of(msg: m.Message | None) -> int:
    assert msg is not None
    return msg.stamp_ns


def assert_prefix_recovered(path: Path, items: Sequence[tuple[str, m.Message]], expected: int,
                            complete: bool = False) -> None:
    """``path`` yields exactly the first ``expected`` written messages, each one intact."""
    reader = RecordingReader(path)
    assert reader.complete == complete
    got = read_all(path)
    assert len(got) >= expected
    original = {key_seq(k, msg): msg for k, msg in items}
    assert all(msg == original[key_seq(k, msg)] for k, msg in got)  # intact
    assert {key_seq(k, msg) for k, msg in got} == {key_seq(k, msg) for k, msg in items[:expected]}
    assert [stamp_of(kv[1]) for kv in got] == sorted(stamp_of(kv[1]) for kv in got)
    assert sum(c.count for c in reader.channels()) == len(got)


def test_truncated_file_is_read_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    items = session(400)
    full = write(tmp_path / "full.mcap", items, chunk_size=2048)
    data = full.read_bytes()
    layout = chunk_layout(full)
    assert len(layout) > 10
    with open(full, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        last = summary.chunk_indexes[-1]
    data_end = last.chunk_start_offset + last.chunk_length + last.message_index_length
    assert data[data_end] == 0x0F  # the data end record (13 bytes), then the summary
    cuts = {8, 9, 30, len(data) - 1, len(data) - 9, *range(8, len(data), len(data) // 13)}
    for start, end, _ in layout[:4] + layout[-2:]:
        cuts |= {start, start + 1, end - 1, end, end + 1}
    recovered = set()
    for cut in sorted(cuts):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        expected = sum(n for _, end, n in layout if end <= cut)
        assert_prefix_recovered(path, items, expected, complete=cut >= data_end + 13)
        recovered.add(expected)
    assert {0, len(items)} < recovered  # empty, partial and complete data sections were cut


def test_zero_filled_tail_is_treated_as_cut(tmp_path: Path) -> None:
    items = session(100)
    full = write(tmp_path / "full.mcap", items, chunk_size=2048)
    _, end, _ = chunk_layout(full)[2]
    path = tmp_path / "zeros.mcap"
    path.write_bytes(full.read_bytes()[:end] + bytes(4096))
    assert_prefix_recovered(path, items, sum(n for _, e, n in chunk_layout(full) if e <= end))


def test_finished_chunks_are_on_disk_while_the_writer_is_open(tmp_path: Path) -> None:
    items = session(300)
    path = tmp_path / "live.mcap"
    w = RecordingWriter(path, chunk_size=2048, fsync=True)
    for key, msg in items:
        w.write(key, msg)
    live = RecordingReader(path)
    live_count = len(list(live.messages()))
    w.close()
    layout = chunk_layout(path)
    assert live_count == sum(n for *_, n in layout[:-1]) > 0  # all but the open chunk
    assert RecordingReader(path).complete and len(read_all(path)) == len(items)


CHILD = """
import sys, time
from graspstate.common import messages as m
from graspstate.common.recording import RecordingWriter
w = RecordingWriter(sys.argv[1], chunk_size=2048)
for i in range(int(sys.argv[2])):
    w.write("graspstate/hand/joint_state", m.example(m.JointState, stamp_ns=i * 1000, seq=i))
print("written", flush=True)
time.sleep(120)
"""


def test_killed_writer_loses_at_most_its_open_chunk(tmp_path: Path) -> None:
    n = 700
    items = [(JS, m.example(m.JointState, stamp_ns=i * 1000, seq=i)) for i in range(n)]
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(n)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    reference = write(tmp_path / "reference.mcap", items, chunk_size=2048)
    layout = chunk_layout(reference)
    expected = sum(c for *_, c in layout[:-1])
    assert 0 < expected < n and path.stat().st_size < reference.stat().st_size
    assert_prefix_recovered(path, items, expected)


@pytest.mark.parametrize("content", [b"", b"\x89MCA", b"not an mcap file at all" * 10,
                                     bytes(range(256)) * 4])
def test_non_mcap_input_raises_recording_error_naming_the_file(tmp_path: Path,
                                                              content: bytes) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    with pytest.raises(RecordingError, match=r"bad\.mcap"):
        RecordingReader(path)
    with pytest.raises(RecordingError, match=r"nothing\.mcap"):
        RecordingReader(tmp_path / "nothing.mcap")
    with pytest.raises(RecordingError):
        RecordingReader(tmp_path)  # a directory


def _corrupt_chunk(tmp_path: Path) -> tuple[bytearray, int, list[tuple[int, int, int]]]:
    full = write(tmp_path / "full.mcap", session(200), chunk_size=2048)
    layout = chunk_layout(full)
    data = bytearray(full.read_bytes())
    start, end, _ = layout[3]
    data[(start + end) // 2] ^= 0xFF  # inside the chunk's compressed data
    return data, start, layout


def test_corrupt_chunk_raises_naming_file_and_offset(tmp_path: Path) -> None:
    data, start, layout = _corrupt_chunk(tmp_path)
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(data)
    reader = RecordingReader(path)  # the summary is intact
    with pytest.raises(RecordingError, match=rf"corrupt.mcap.*chunk at byte {start}"):
        list(reader.messages())
    cut = tmp_path / "corrupt_cut.mcap"  # no summary: the scan meets the bad chunk
    cut.write_bytes(data[: layout[-1][1]])
    with pytest.raises(RecordingError, match=rf"corrupt_cut.mcap.*CHUNK record at byte {start}"):
        RecordingReader(cut)


def test_undecodable_payload_raises_with_the_key(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    with RecordingWriter(path) as w:
        w.write(JS, m.example(m.JointState, stamp_ns=1))
        w.write_raw(JS, m.encode(m.example(m.GroundTruth, stamp_ns=2)), 2)
    reader = RecordingReader(path)
    with pytest.raises(RecordedMessageError) as err:
        list(reader.messages())
    assert isinstance(err.value, m.MessageError) and isinstance(err.value, RecordingError)
    text = str(err.value)
    assert "r.mcap" in text and JS in text and "JointState" in text, text
    assert [r.stamp_ns for r in reader.messages(decode=False)] == [1, 2]


SMALL = session(60)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), min_size=1, max_size=6),
       st.floats(0.05, 1.0))
def test_damaged_files_read_or_raise_recording_error(flips: list[tuple[float, int]],
                                                     keep: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = write(Path(tmp) / "r.mcap", SMALL, chunk_size=1024)
        data = bytearray(path.read_bytes())
        for where, value in flips:
            data[int(where * (len(data) - 1))] = value
        path.write_bytes(data[: max(8, int(keep * len(data)))])
        try:
            reader = RecordingReader(path)
            reader.channels()
            got = list(reader.messages())
        except RecordingError as exc:
            assert "r.mcap" in str(exc)
            return
        original = {key_seq(k, msg): msg for k, msg in SMALL}
        for rec in got:  # what is read without an error is what was written
            assert rec.message == original.get(key_seq(rec.key, rec.message))
