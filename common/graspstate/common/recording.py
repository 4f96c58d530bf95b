"""MCAP recordings of graspstate messages: write, read back in time order, survive a crash.

Layout of a file written here: one channel per full key (``graspstate/hand/joint_state``),
``message_encoding="msgpack"``, one schema per message type (``encoding="jsonschema"``, name = the
type name, data = :func:`graspstate.common.schemas.schema_json`), zstd chunks, and two times per
message (both ns):

- ``publish_time`` = the message's ``stamp_ns``: sensor time, on the robot's clock;
- ``log_time`` = when the message was received, if the writer was given that
  (``receive_ns``: the recorder service passes its host's wall clock, ``time.time_ns()``, taken
  in the Zenoh callback), else ``stamp_ns`` as well (files made by ``graspstate sim`` and
  ``graspstate eval``: ``log_time = publish_time = stamp_ns``).

A recorded live session thus keeps its real latencies: ``log_time - publish_time`` is a message's
delay from its sensor stamp to the recorder (plus the offset between the two clocks). The writer
notes which kind of file it made in a metadata record named ``"graspstate.timing"``
(``{"log_time": "stamp"}`` or ``{"log_time": "receive"}``) and names itself ``graspstate/2`` in
the header (files of the earlier writer, ``graspstate``, all have ``log_time = publish_time``).

Reading, "time" means sensor time (``stamp_ns`` = ``publish_time``) unless a call is given
``timing="receive"`` (``log_time``): :meth:`RecordingReader.messages` orders and filters by the
chosen time, and so do :meth:`~RecordingReader.first`, :meth:`~RecordingReader.channels` (first
and last time) and :meth:`~RecordingReader.span_ns`. For files with ``log_time = publish_time``
both give the same. MCAP indexes messages by ``log_time`` only, so for a file whose log times are
receive times (or one that does not say: cut short, or from elsewhere) the reader makes one pass
over the chunks on the first sensor-time query to learn each chunk's stamp range (message headers
only, no payload parsed); messages are then merged chunk by chunk in stamp order, with only the
chunks whose stamp ranges reach the current stamp in memory.

Crash safety: the writer hands each finished chunk (and its message index) to the OS at once, so a
killed recorder loses at most the chunk it had open. Such a file has no summary and no footer;
:class:`RecordingReader` then scans it record by record and keeps everything up to the last
complete record (``complete`` is False). A record that is complete but broken (bad CRC, does not
decompress or parse) is corruption, not truncation, and raises :class:`RecordingError`.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Literal, cast, get_args

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import get_chunk_data_stream
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from graspstate.common.log import get_logger
from graspstate.common.mcap_io import (
    HEAD,
    MAGIC,
    ChunkRef,
    CorruptRecordError,
    FlushingFile,
    index_times,
    parse_body,
    read_record,
    scan,
)
from graspstate.common.messages import (
    MESSAGE_TYPES,
    Message,
    MessageError,
    SceneInit,
    decode,
    encode,
    type_for_key,
)
from graspstate.common.schemas import schema_json

_log = get_logger("recording")

_TYPES = {kind.__name__: kind for kind in MESSAGE_TYPES}

Timing = Literal["sensor", "receive"]
"""Which time orders and filters a read: ``sensor`` = the stamp (MCAP ``publish_time``),
``receive`` = the receive time (MCAP ``log_time``)."""
TIMINGS: tuple[str, ...] = get_args(Timing)
TIMING_METADATA = "graspstate.timing"  # metadata record: {"log_time": "stamp" | "receive"}
# The header's library, up to its `;`. Files whose library is the older "graspstate" (without
# the marker) were written before receive times existed: their log times are their stamps.
LIBRARY = "graspstate/2"
_LIBRARY_STAMPS_ONLY = "graspstate"
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # a message record: channel id, sequence, log, publish time
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


class RecordingError(ValueError):
    """A recording cannot be written or read; the text names the file (and channel/offset)."""


class RecordedMessageError(RecordingError, MessageError):
    """One message of a recording is bad (its payload does not decode, or its key has no type).

    Both a :class:`RecordingError` and a :class:`MessageError`; the text names the file and key."""


def check_timing(timing: str) -> Timing:
    """``timing`` if it is one of :data:`TIMINGS`, else ValueError naming the choices."""
    if timing not in TIMINGS:
        raise ValueError(f"timing {timing!r} is not one of {', '.join(TIMINGS)}")
    return cast(Timing, timing)


@dataclass(frozen=True)
class ChannelInfo:
    """One channel (= key) of a recording: message type name, count, first/last time (ns; the
    stamp, or the receive time when read with ``timing="receive"``)."""

    key: str
    type_name: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        """Mean message rate over the channel's span; 0.0 with fewer than two distinct stamps."""
        if self.count < 2 or self.last_ns <= self.first_ns:
            return 0.0
        return (self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9)


@dataclass(frozen=True)
class RecordedMessage:
    """A message as recorded: full key, sensor stamp (ns, MCAP ``publish_time``), msgpack
    payload, the decoded message (``None`` when read with ``decode=False``), and the MCAP
    ``log_time`` (ns): the receive time on the recorder host's wall clock for a recorded live
    session, equal to ``stamp_ns`` for files written from stamps. The reader always sets
    ``log_time_ns``; a message built without it reads as received at its stamp."""

    key: str
    stamp_ns: int
    data: bytes
    message: Message | None
    log_time_ns: int | None = None

    @property
    def receive_ns(self) -> int:
        """The receive time (ns): ``log_time_ns``, or ``stamp_ns`` when there is none."""
        return self.stamp_ns if self.log_time_ns is None else self.log_time_ns

    def time_ns(self, timing: Timing = "sensor") -> int:
        """``stamp_ns`` (``timing="sensor"``) or :attr:`receive_ns` (``"receive"``), ns."""
        return self.receive_ns if timing == "receive" else self.stamp_ns


def _name(kind: type[Message] | None) -> str:
    return kind.__name__ if kind is not None else "untyped payloads"


def _check_time(path: Path, key: str, name: str, time_ns: object) -> int:
    if isinstance(time_ns, bool) or not isinstance(time_ns, int) or not 0 <= time_ns < 1 << 63:
        raise RecordingError(
            f"{path}: key `{key}`: {name} {time_ns!r} is not an int in [0, 2**63)")
    return time_ns


def _check_stamp(path: Path, key: str, stamp_ns: object) -> int:
    return _check_time(path, key, "stamp_ns", stamp_ns)


class RecordingWriter:
    """Writes messages to a new MCAP file (a context manager; ``close`` finishes the file).

    ``chunk_size`` (bytes, uncompressed) bounds what a crash can lose when ``flush_every_chunk``;
    ``fsync`` also forces each chunk to the disk (survives power loss, costs a sync per chunk)."""

    def __init__(self, path: str | os.PathLike[str], *, chunk_size: int = 1 << 20,
                 compression: str = "zstd", flush_every_chunk: bool = True,
                 fsync: bool = False) -> None:
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise RecordingError(f"{self.path}: compression {compression!r} is not one of "
                                 f"{', '.join(_COMPRESSION)}")
        if chunk_size <= 0:
            raise RecordingError(f"{self.path}: chunk_size {chunk_size} must be > 0")
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create: {exc.strerror}") from exc
        self._fsync = fsync
        try:
            # mcap's Writer only calls write() and tell(), which FlushingFile has.
            stream = (cast(IO[bytes], FlushingFile(self._file, fsync)) if flush_every_chunk
                      else self._file)
            self._writer = Writer(stream, chunk_size=chunk_size,
                                  compression=_COMPRESSION[compression])
            self._writer.start(profile="", library=f"{LIBRARY}; {LIBRARY_IDENTIFIER}")
        except BaseException:
            self._file.close()  # no object is returned to close it later
            raise
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, type[Message] | None]] = {}
        self._closed = False
        self._receive = False  # a message had a receive time (log_time need not be its stamp)
        self.count = 0  # messages written

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _channel(self, key: str, kind: type[Message] | None) -> int:
        """The channel of ``key``, registered on first use; ``kind`` None: no schema."""
        entry = self._channels.get(key)
        if entry is not None:
            if entry[1] is not kind:
                raise RecordedMessageError(f"{self.path}: key `{key}` already carries "
                                           f"{_name(entry[1])}, not {_name(kind)}")
            return entry[0]
        if not isinstance(key, str) or not key.strip("/"):
            raise RecordingError(f"{self.path}: invalid key {key!r}")
        try:
            expected: type[Message] | None = type_for_key(key)
        except MessageError:
            expected = kind  # a key outside KEYS: any message type (or none) may go on it
        if expected is not kind:
            raise RecordedMessageError(f"{self.path}: key `{key}` carries {_name(expected)}, "
                                       f"not {_name(kind)}")
        schema_id = 0  # MCAP's "no schema"
        if kind is not None:
            schema_id = self._schema_ids.get(kind.__name__, 0)
            if not schema_id:
                schema_id = self._schema_ids[kind.__name__] = self._writer.register_schema(
                    name=kind.__name__, encoding=SchemaEncoding.JSONSchema,
                    data=schema_json(kind).encode())
        channel_id = self._writer.register_channel(
            topic=key, message_encoding=MessageEncoding.MessagePack, schema_id=schema_id)
        self._channels[key] = (channel_id, kind)
        return channel_id

    def _add(self, key: str, kind: type[Message] | None, data: bytes, stamp_ns: int,
             seq: int, receive_ns: int | None) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: write after close")
        channel_id = self._channel(key, kind)
        log_time = stamp_ns
        if receive_ns is not None:
            log_time = _check_time(self.path, key, "receive_ns", receive_ns)
            self._receive = True
        try:
            self._writer.add_message(channel_id, log_time=log_time, data=data,
                                     publish_time=stamp_ns, sequence=seq & 0xFFFFFFFF)
        except OSError as exc:
            raise RecordingError(f"{self.path}: write failed: {exc.strerror}") from exc
        self.count += 1

    def write(self, key: str, msg: Message, *, receive_ns: int | None = None) -> None:
        """Encode ``msg`` and record it on ``key`` at ``msg.stamp_ns`` (``publish_time``), with
        ``receive_ns`` (ns, wall clock at receipt) as ``log_time``, or ``msg.stamp_ns`` too."""
        if not isinstance(msg, Message):
            raise RecordingError(f"{self.path}: key `{key}`: {type(msg).__name__} is not a Message")
        self._add(key, type(msg), encode(msg), _check_stamp(self.path, key, msg.stamp_ns), msg.seq,
                  receive_ns)

    def write_raw(self, key: str, data: bytes, stamp_ns: int,
                  kind: type[Message] | None = None, *, receive_ns: int | None = None) -> None:
        """Record an already-encoded msgpack payload as it is (not decoded nor checked here: a bad
        payload surfaces when read). ``kind`` defaults to the key's type (``type_for_key``); a
        key without one gets a channel without schema, read back undecoded. ``stamp_ns`` (the
        payload's stamp, ns) becomes ``publish_time``; ``receive_ns`` (ns, wall clock at
        receipt) the ``log_time``, which is ``stamp_ns`` when it is None."""
        if kind is None:
            try:
                kind = type_for_key(key)
            except MessageError:
                kind = None
        elif kind not in MESSAGE_TYPES:
            raise RecordingError(f"{self.path}: key `{key}`: {kind!r} is not a message type")
        self._add(key, kind, bytes(data), _check_stamp(self.path, key, stamp_ns), 0, receive_ns)

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.add_metadata(
                TIMING_METADATA, {"log_time": "receive" if self._receive else "stamp"})
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise RecordingError(f"{self.path}: finishing failed: {exc.strerror}") from exc
        finally:
            self._file.close()


@dataclass
class _StampIndex:
    """What one pass over the chunks' message headers gives for sensor-time reads."""

    bounds: dict[int, tuple[int, int]]  # chunk offset -> (first, last) stamp (publish_time)
    times: dict[int, list[int]]  # channel id -> stamps
    receive: bool  # some message's log_time differs from its publish_time


class RecordingReader:
    """Reads an MCAP recording (any MCAP file whose channels carry graspstate messages).

    Uses the summary when the file has one; otherwise (a recorder killed mid-file) scans the data
    section up to the last complete record (``complete`` is False if it ends early). Raises
    :class:`RecordingError` naming the file when it is missing, not MCAP, or corrupt.

    Every time-ordered or time-filtered call takes ``timing``: ``"sensor"`` (the default: the
    stamps, MCAP ``publish_time``) or ``"receive"`` (MCAP ``log_time``), see the module text."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        # False: the file ends inside its data section (a killed recorder); what it has up to
        # its last complete record is read
        self.complete = True
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: list[ChunkRef] = []
        self._loose: list[tuple[int, McapMessage]] = []  # unchunked messages (offset, record)
        self._times: dict[int, list[int]] | None = None  # channel id -> log times (channels())
        self._kinds: dict[int, type[Message] | None] = {}
        # The writer's marker: "stamp" (log_time = publish_time everywhere), "receive", or None
        # (no marker: an older file, a file from elsewhere, or one cut short)
        self._log_time: str | None = None
        self._stamps: _StampIndex | None = None
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                if f.read(len(MAGIC)) != MAGIC:
                    raise RecordingError(f"{self.path}: not an MCAP file (no MCAP magic)")
                if not self._read_summary(f, size):
                    self._scan(f, size)
                if self._log_time is None and self._library(f, size) == _LIBRARY_STAMPS_ONLY:
                    self._log_time = "stamp"
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read: {exc.strerror or exc}") from exc

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Nothing to release (every read opens the file itself); for symmetry with the writer."""

    def _read_summary(self, f: IO[bytes], size: int) -> bool:
        f.seek(size - len(MAGIC))
        if size < 2 * len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            _log.warning("%s has no footer (cut short?): scanning it", self.path)
            return False
        try:
            f.seek(0)  # SeekingReader reads the leading magic from where the stream stands
            summary = SeekingReader(f).get_summary()
        except Exception as exc:  # any damage in the summary: the data section still counts
            _log.warning("%s: unreadable summary (%s): scanning it", self.path, exc)
            return False
        if summary is None or not summary.chunk_indexes or not summary.channels:
            return False  # unchunked or summary-less files: a scan finds their messages
        self._schemas = dict(summary.schemas)
        self._channels = dict(summary.channels)
        for ci in summary.chunk_indexes:
            offsets = ci.message_index_offsets
            self._chunks.append(ChunkRef(
                ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                frozenset(offsets) if offsets else None,
                min(offsets.values()) if offsets else 0, ci.message_index_length))
        for mi in summary.metadata_indexes:
            if mi.name == TIMING_METADATA:
                self._log_time = self._read_timing_marker(f, mi.offset, size)
        return True

    def _library(self, f: IO[bytes], size: int) -> str | None:
        """The header's library up to its first ``;`` (None if the header does not parse)."""
        record = read_record(f, len(MAGIC), size)
        if record is None or record[0] != Opcode.HEADER:
            return None
        try:
            return Header.read(ReadDataStream(io.BytesIO(record[1]))).library.split(";")[0]
        except Exception:
            return None

    def _read_timing_marker(self, f: IO[bytes], offset: int, size: int) -> str | None:
        """The ``log_time`` entry of the writer's timing metadata record (None if unreadable:
        then the stamps are found by a pass over the chunks, which is only slower)."""
        try:
            record = read_record(f, offset, size)
            if record is None or record[0] != Opcode.METADATA:
                raise ValueError("no metadata record there")
            value = Metadata.read(ReadDataStream(io.BytesIO(record[1]))).metadata.get("log_time")
        except Exception as exc:
            _log.warning("%s: unreadable %s metadata (%s)", self.path, TIMING_METADATA, exc)
            return None
        return value if value in ("stamp", "receive") else None

    def _scan(self, f: IO[bytes], size: int) -> None:
        try:
            found = scan(f, size)
        except CorruptRecordError as exc:
            raise RecordingError(f"{self.path}: {exc}") from exc
        self.complete = found.finished
        if not found.finished:
            _log.warning("%s: read %d of %d bytes (recording cut short?)", self.path, found.end,
                         size)
        self._schemas, self._channels = found.schemas, found.channels
        self._chunks, self._loose, self._times = found.chunks, found.loose, found.times

    # -- times --------------------------------------------------------------------------------

    def _log_times(self) -> dict[int, list[int]]:
        """Log times per channel id, from the message indexes where the file has them."""
        if self._times is not None:
            return self._times
        times: dict[int, list[int]] = {}
        size = os.path.getsize(self.path)
        with open(self.path, "rb") as f:
            for ref in self._chunks:
                if ref.index_length:
                    if not 0 <= ref.index_offset <= ref.index_offset + ref.index_length <= size:
                        # a damaged summary: do not try to read gigabytes past the end
                        raise RecordingError(
                            f"{self.path}: corrupt chunk index: message index at byte "
                            f"{ref.index_offset} + {ref.index_length} lies past the file end "
                            f"({size} bytes)")
                    f.seek(ref.index_offset)
                    try:
                        found = index_times(f.read(ref.index_length))
                    except struct.error as exc:
                        raise RecordingError(f"{self.path}: corrupt message index at byte "
                                             f"{ref.index_offset}: {exc}") from exc
                else:
                    found = {}
                    for m in self._chunk_messages(f, ref):
                        found.setdefault(m.channel_id, []).append(m.log_time)
                for channel_id, stamps in found.items():
                    times.setdefault(channel_id, []).extend(stamps)
            for _, m in self._loose:
                times.setdefault(m.channel_id, []).append(m.log_time)
        self._times = times
        return times

    def _stamp_index(self) -> _StampIndex:
        """Each chunk's stamp range and each channel's stamps: from the log times when the
        writer's marker says they are the stamps, else from one pass over the message headers
        of every chunk (decompressed one at a time; payloads are not parsed)."""
        if self._stamps is not None:
            return self._stamps
        if self._log_time == "stamp":
            self._stamps = _StampIndex({r.offset: (r.start_ns, r.end_ns) for r in self._chunks},
                                       self._log_times(), receive=False)
            return self._stamps
        bounds: dict[int, tuple[int, int]] = {}
        times: dict[int, list[int]] = {}
        receive = False
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            for ref in self._chunks:
                lo, hi = 1 << 64, -1
                for channel_id, log_time, publish_time in self._chunk_headers(f, ref, size):
                    times.setdefault(channel_id, []).append(publish_time)
                    lo, hi = min(lo, publish_time), max(hi, publish_time)
                    receive = receive or log_time != publish_time
                if hi >= 0:
                    bounds[ref.offset] = (lo, hi)
        for _, m in self._loose:
            times.setdefault(m.channel_id, []).append(m.publish_time)
            receive = receive or m.log_time != m.publish_time
        self._stamps = _StampIndex(bounds, times, receive)
        return self._stamps

    def _chunk_headers(self, f: IO[bytes], ref: ChunkRef,
                       size: int) -> Iterator[tuple[int, int, int]]:
        """``(channel id, log_time, publish_time)`` of every message in the chunk at ``ref``."""
        record = read_record(f, ref.offset, size)
        try:
            if record is None or record[0] != Opcode.CHUNK:
                raise ValueError("no chunk record there")
            stream, length = get_chunk_data_stream(
                Chunk.read(ReadDataStream(io.BytesIO(record[1]))), validate_crc=True)
            data = stream.read(length)
            pos, heads = 0, []
            while pos + HEAD.size <= length:
                opcode, body_length = HEAD.unpack_from(data, pos)
                if opcode == Opcode.MESSAGE:
                    channel_id, _, log_time, publish_time = _MESSAGE_HEAD.unpack_from(
                        data, pos + HEAD.size)
                    heads.append((channel_id, log_time, publish_time))
                pos += HEAD.size + body_length
        except Exception as exc:
            raise RecordingError(f"{self.path}: corrupt chunk at byte {ref.offset}: {exc}") from exc
        return iter(heads)

    def _channel_times(self, timing: Timing) -> dict[int, list[int]]:
        return self._log_times() if timing == "receive" else self._stamp_index().times

    def has_receive_times(self) -> bool:
        """True when some message's ``log_time`` differs from its stamp (a recorded live
        session); False for files written from stamps (sim, eval), whose two timings agree."""
        if self._log_time == "stamp":
            return False
        return self._stamp_index().receive

    # -- channels ---------------------------------------------------------------------------

    def channels(self, timing: Timing = "sensor") -> list[ChannelInfo]:
        """Every channel, sorted by key, with its message count and first/last time (ns: the
        stamps, or the receive times with ``timing="receive"``)."""
        times = self._channel_times(check_timing(timing))
        out = []
        for channel_id, ch in self._channels.items():
            stamps = times.get(channel_id, [])
            schema = self._schemas.get(ch.schema_id)
            out.append(ChannelInfo(key=ch.topic, type_name=schema.name if schema else "",
                                   count=len(stamps), first_ns=min(stamps, default=0),
                                   last_ns=max(stamps, default=0)))
        return sorted(out, key=lambda c: c.key)

    def span_ns(self, timing: Timing = "sensor") -> tuple[int, int] | None:
        """``(first, last)`` time (ns) over all channels, or None for a recording without
        messages."""
        chans = [c for c in self.channels(timing) if c.count]
        if not chans:
            return None
        return min(c.first_ns for c in chans), max(c.last_ns for c in chans)

    # -- messages ---------------------------------------------------------------------------

    def _select(self, keys: Iterable[str] | str | None) -> set[int] | None:
        """Channel ids whose key equals, or ends with ``/`` + , one of ``keys``."""
        if keys is None:
            return None
        wanted = [keys] if isinstance(keys, str) else list(keys)
        out: set[int] = set()
        for k in wanted:
            k = k.strip("/")
            out.update(cid for cid, ch in self._channels.items()
                       if ch.topic == k or ch.topic.endswith("/" + k))
        return out

    def _chunk_messages(self, f: IO[bytes], ref: ChunkRef) -> list[McapMessage]:
        record = read_record(f, ref.offset, os.fstat(f.fileno()).st_size)
        try:
            if record is None or record[0] != Opcode.CHUNK:
                raise RecordingError("no chunk record there")
            return [r for r in parse_body(*record) if isinstance(r, McapMessage)]
        except Exception as exc:
            raise RecordingError(f"{self.path}: corrupt chunk at byte {ref.offset}: {exc}") from exc

    def _kind(self, channel: Channel) -> type[Message] | None:
        """The message type of a channel: its schema's name, else its key's; None if neither
        is a graspstate type (such a channel's messages are yielded undecoded)."""
        if channel.id in self._kinds:
            return self._kinds[channel.id]
        if channel.message_encoding != MessageEncoding.MessagePack:
            raise RecordingError(f"{self.path}: channel `{channel.topic}` is "
                                 f"{channel.message_encoding!r}, not msgpack")
        schema = self._schemas.get(channel.schema_id)
        kind = _TYPES.get(schema.name) if schema else None
        if kind is None:
            try:
                kind = type_for_key(channel.topic)
            except MessageError:
                _log.warning("%s: channel `%s` (schema %s) has no known message type: its "
                             "messages are not decoded", self.path, channel.topic,
                             schema.name if schema else None)
        self._kinds[channel.id] = kind
        return kind

    def messages(self, keys: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None, decode: bool = True,
                 timing: Timing = "sensor") -> Iterator[RecordedMessage]:
        """Messages in time order (equal times in file order), optionally only on ``keys``
        (full keys or suffixes such as ``hand/joint_state``) and with
        ``start_ns <= time <= end_ns`` (ns, both bounds inclusive). The time is the stamp
        (``timing="sensor"``, MCAP ``publish_time``) or the receive time (``"receive"``, MCAP
        ``log_time``). With ``decode``, each message of a known type is decoded (a payload that
        does not decode raises :class:`RecordedMessageError`); channels without a graspstate
        type yield ``None``."""
        check_timing(timing)
        wanted = self._select(keys)
        if start_ns is not None and end_ns is not None and end_ns < start_ns:
            raise ValueError(f"end_ns {end_ns} is before start_ns {start_ns}")
        if timing == "receive":
            bounds = {r.offset: (r.start_ns, r.end_ns) for r in self._chunks}
        else:
            bounds = self._stamp_index().bounds
        return self._iter(wanted, start_ns, end_ns, decode, timing, bounds)

    def _iter(self, wanted: set[int] | None, start_ns: int | None, end_ns: int | None,
              decode_: bool, timing: Timing,
              bounds: dict[int, tuple[int, int]]) -> Iterator[RecordedMessage]:
        time_of: Callable[[McapMessage], int] = (
            (lambda m: m.log_time) if timing == "receive" else (lambda m: m.publish_time))

        def keep(m: McapMessage) -> bool:
            t = time_of(m)
            return ((wanted is None or m.channel_id in wanted)
                    and (start_ns is None or t >= start_ns)
                    and (end_ns is None or t <= end_ns))

        # A k-way merge: a chunk enters the heap keyed by its first time and is replaced by its
        # messages when it reaches the top; every message of a chunk is at or after that time,
        # so the heap yields (time, chunk offset, index in chunk) order, reading chunks lazily.
        # Chunks without messages have no bounds and are left out.
        if wanted is not None and not wanted:
            return
        heap: list[tuple[int, int, int, object]] = []
        for ref in self._chunks:
            span = bounds.get(ref.offset)
            if (span is not None and (start_ns is None or span[1] >= start_ns)
                    and (end_ns is None or span[0] <= end_ns)
                    and (wanted is None or ref.channel_ids is None or ref.channel_ids & wanted)):
                heap.append((span[0], ref.offset, -1, ref))
        heap.extend((time_of(m), off, 0, m) for off, m in self._loose if keep(m))
        heapq.heapify(heap)
        with open(self.path, "rb") as f:
            while heap:
                _, offset, index, item = heapq.heappop(heap)
                if index < 0:
                    assert isinstance(item, ChunkRef)
                    for i, m in enumerate(self._chunk_messages(f, item)):
                        if keep(m):
                            heapq.heappush(heap, (time_of(m), offset, i, m))
                    continue
                assert isinstance(item, McapMessage)
                yield self._recorded(item, offset, decode_)

    def _recorded(self, m: McapMessage, offset: int, decode_: bool) -> RecordedMessage:
        channel = self._channels.get(m.channel_id)
        if channel is None:
            raise RecordingError(f"{self.path}: message in record at byte {offset} refers to "
                                 f"unknown channel id {m.channel_id}")
        msg = None
        kind = self._kind(channel) if decode_ else None
        if kind is not None:
            try:
                msg = decode(kind, m.data)
            except MessageError as exc:
                raise RecordedMessageError(
                    f"{self.path}: key `{channel.topic}` at {m.publish_time} ns (record at byte "
                    f"{offset}): {exc}") from None
        return RecordedMessage(channel.topic, m.publish_time, bytes(m.data), msg, m.log_time)

    def first(self, key: str, timing: Timing = "sensor") -> Message | None:
        """The first decoded message on ``key`` (full key or suffix) in ``timing`` order, or
        None if it has none."""
        for rec in self.messages(keys=[key], timing=timing):
            return rec.message
        return None


def read_scene_init(path: Path | str) -> SceneInit:
    """The SceneInit of the recording at ``path``: the single ``.../scene/init`` channel's first
    message. :class:`RecordingError` naming the file when there is none, or several."""
    with RecordingReader(path) as reader:
        keys = [c.key for c in reader.channels() if c.key.endswith("scene/init")]
        scene = reader.first(keys[0]) if len(keys) == 1 else None
    if not isinstance(scene, SceneInit):
        raise RecordingError(f"{path}: no single `.../scene/init` channel with a SceneInit")
    return scene
