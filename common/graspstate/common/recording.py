"""MCAP recordings of graspstate messages: write, read back in time order, survive a crash.

Layout of a file written here: one channel per full key (``graspstate/hand/joint_state``),
``message_encoding="msgpack"``, one schema per message type (``encoding="jsonschema"``, name = the
type name, data = :func:`graspstate.common.schemas.schema_json`), zstd chunks, and
``log_time = publish_time = stamp_ns`` (the robot's clock, ns), so "time" below always means
``stamp_ns``.

Crash safety: the writer hands each finished chunk (and its message index) to the OS at once, so a
killed recorder loses at most the chunk it had open. Such a file has no summary and no footer;
:class:`RecordingReader` then scans it record by record and keeps everything up to the last
complete record (``complete`` is False). A record that is complete but broken (bad CRC, does not
decompress or parse) is corruption, not truncation, and raises :class:`RecordingError`.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, cast

from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from graspstate.common.log import get_logger
from graspstate.common.mcap_io import (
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
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


class RecordingError(ValueError):
    """A recording cannot be written or read; the text names the file (and channel/offset)."""


class RecordedMessageError(RecordingError, MessageError):
    """One message of a recording is bad (its payload does not decode, or its key has no type).

    Both a :class:`RecordingError` and a :class:`MessageError`; the text names the file and key."""


@dataclass(frozen=True)
class ChannelInfo:
    """One channel (= key) of a recording: message type name, count, first/last stamp (ns)."""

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
    """A message as recorded: full key, stamp (ns), msgpack payload, and the decoded message
    (``None`` when read with ``decode=False``)."""

    key: str
    stamp_ns: int
    data: bytes
    message: Message | None


def _name(kind: type[Message] | None) -> str:
    return kind.__name__ if kind is not None else "untyped payloads"


def _check_stamp(path: Path, key: str, stamp_ns: object) -> int:
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int) or not 0 <= stamp_ns < 1 << 63:
        raise RecordingError(
            f"{path}: key `{key}`: stamp_ns {stamp_ns!r} is not an int in [0, 2**63)")
    return stamp_ns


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
            self._writer.start(profile="", library=f"graspstate; {LIBRARY_IDENTIFIER}")
        except BaseException:
            self._file.close()  # no object is returned to close it later
            raise
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, type[Message] | None]] = {}
        self._closed = False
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
             seq: int) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: write after close")
        channel_id = self._channel(key, kind)
        try:
            self._writer.add_message(channel_id, log_time=stamp_ns, data=data,
                                     publish_time=stamp_ns, sequence=seq & 0xFFFFFFFF)
        except OSError as exc:
            raise RecordingError(f"{self.path}: write failed: {exc.strerror}") from exc
        self.count += 1

    def write(self, key: str, msg: Message) -> None:
        """Encode ``msg`` and record it on ``key`` at ``msg.stamp_ns``."""
        if not isinstance(msg, Message):
            raise RecordingError(f"{self.path}: key `{key}`: {type(msg).__name__} is not a Message")
        self._add(key, type(msg), encode(msg), _check_stamp(self.path, key, msg.stamp_ns), msg.seq)

    def write_raw(self, key: str, data: bytes, stamp_ns: int,
                  kind: type[Message] | None = None) -> None:
        """Record an already-encoded msgpack payload as it is (not decoded nor checked here: a bad
        payload surfaces when read). ``kind`` defaults to the key's type (``type_for_key``); a
        key without one gets a channel without schema, read back undecoded."""
        if kind is None:
            try:
                kind = type_for_key(key)
            except MessageError:
                kind = None
        elif kind not in MESSAGE_TYPES:
            raise RecordingError(f"{self.path}: key `{key}`: {kind!r} is not a message type")
        self._add(key, kind, bytes(data), _check_stamp(self.path, key, stamp_ns), 0)

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise RecordingError(f"{self.path}: finishing failed: {exc.strerror}") from exc
        finally:
            self._file.close()


class RecordingReader:
    """Reads an MCAP recording (any MCAP file whose channels carry graspstate messages).

    Uses the summary when the file has one; otherwise (a recorder killed mid-file) scans the data
    section up to the last complete record (``complete`` is False if it ends early). Raises
    :class:`RecordingError` naming the file when it is missing, not MCAP, or corrupt."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        # False: the file ends inside its data section (a killed recorder); what it has up to
        # its last complete record is read
        self.complete = True
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunks: list[ChunkRef] = []
        self._loose: list[tuple[int, McapMessage]] = []  # unchunked messages (offset, record)
        self._times: dict[int, list[int]] | None = None  # channel id -> stamps (for channels())
        self._kinds: dict[int, type[Message] | None] = {}
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                if f.read(len(MAGIC)) != MAGIC:
                    raise RecordingError(f"{self.path}: not an MCAP file (no MCAP magic)")
                if not self._read_summary(f, size):
                    self._scan(f, size)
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
        return True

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

    # -- channels ---------------------------------------------------------------------------

    def _channel_times(self) -> dict[int, list[int]]:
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
        self._times = times
        return times

    def channels(self) -> list[ChannelInfo]:
        """Every channel, sorted by key, with its message count and first/last stamp."""
        times = self._channel_times()
        out = []
        for channel_id, ch in self._channels.items():
            stamps = times.get(channel_id, [])
            schema = self._schemas.get(ch.schema_id)
            out.append(ChannelInfo(key=ch.topic, type_name=schema.name if schema else "",
                                   count=len(stamps), first_ns=min(stamps, default=0),
                                   last_ns=max(stamps, default=0)))
        return sorted(out, key=lambda c: c.key)

    def span_ns(self) -> tuple[int, int] | None:
        """``(first, last)`` stamp over all channels, or None for a recording without messages."""
        chans = [c for c in self.channels() if c.count]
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
                 end_ns: int | None = None, decode: bool = True) -> Iterator[RecordedMessage]:
        """Messages in time order (``stamp_ns``; equal stamps in file order), optionally only on
        ``keys`` (full keys or suffixes such as ``hand/joint_state``) and with
        ``start_ns <= stamp_ns <= end_ns`` (both bounds inclusive). With ``decode``, each message
        of a known type is decoded (a payload that does not decode raises
        :class:`RecordedMessageError`); channels without a graspstate type yield ``None``."""
        wanted = self._select(keys)
        if start_ns is not None and end_ns is not None and end_ns < start_ns:
            raise ValueError(f"end_ns {end_ns} is before start_ns {start_ns}")
        return self._iter(wanted, start_ns, end_ns, decode)

    def _iter(self, wanted: set[int] | None, start_ns: int | None, end_ns: int | None,
              decode_: bool) -> Iterator[RecordedMessage]:
        def keep(m: McapMessage) -> bool:
            return ((wanted is None or m.channel_id in wanted)
                    and (start_ns is None or m.log_time >= start_ns)
                    and (end_ns is None or m.log_time <= end_ns))

        # A k-way merge: a chunk enters the heap keyed by its first stamp and is replaced by its
        # messages when it reaches the top; every message of a chunk is at or after that stamp,
        # so the heap yields (stamp, chunk offset, index in chunk) order, reading chunks lazily.
        if wanted is not None and not wanted:
            return
        heap: list[tuple[int, int, int, object]] = [
            (ref.start_ns, ref.offset, -1, ref) for ref in self._chunks
            if (start_ns is None or ref.end_ns >= start_ns)
            and (end_ns is None or ref.start_ns <= end_ns)
            and (wanted is None or ref.channel_ids is None or ref.channel_ids & wanted)]
        heap.extend((m.log_time, off, 0, m) for off, m in self._loose if keep(m))
        heapq.heapify(heap)
        with open(self.path, "rb") as f:
            while heap:
                _, offset, index, item = heapq.heappop(heap)
                if index < 0:
                    assert isinstance(item, ChunkRef)
                    for i, m in enumerate(self._chunk_messages(f, item)):
                        if keep(m):
                            heapq.heappush(heap, (m.log_time, offset, i, m))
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
                    f"{self.path}: key `{channel.topic}` at {m.log_time} ns (record at byte "
                    f"{offset}): {exc}") from None
        return RecordedMessage(channel.topic, m.log_time, bytes(m.data), msg)

    def first(self, key: str) -> Message | None:
        """The first decoded message on ``key`` (full key or suffix), or None if it has none."""
        for rec in self.messages(keys=[key]):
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
