"""Format-level helpers for :mod:`graspstate.common.recording`: raw MCAP records, no messages.

mcap's own readers either need the summary (absent after a crash) or raise on the first
incomplete record without telling where it was; these helpers read one record at a known offset
and say whether it is complete, so the recording reader can keep everything before a torn tail.
"""

from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
HEAD = struct.Struct("<BQ")  # every MCAP record starts with: opcode (1 byte), body length (8 bytes)


class CorruptRecordError(ValueError):
    """A complete record that cannot be parsed (bad CRC, bad compression, inconsistent)."""


def opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode 0x{opcode:02x}"


class FlushingFile:
    """Output stream for ``mcap.Writer`` that hands every write to the OS immediately.

    The chunked writer only writes whole records (header, a finished chunk, its message index, the
    summary), so this flushes exactly once per finished chunk and never splits a record across a
    flush. Not an ``io.RawIOBase``, so mcap does not wrap it in a buffer of its own."""

    def __init__(self, file: IO[bytes], fsync: bool) -> None:
        self._file = file
        self._fsync = fsync

    def write(self, data: bytes) -> int:
        n = self._file.write(data)
        if data:
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        return n

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()


@dataclass(frozen=True)
class ChunkRef:
    """Where a chunk is and what it holds, from the summary's chunk index or from a scan."""

    offset: int  # of the chunk record's opcode byte
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None: unknown until the chunk is read
    index_offset: int = 0  # start and length of its message index records (0: none)
    index_length: int = 0


def parse_body(opcode: int, body: bytes) -> list[McapRecord]:
    """The records in one record body: a chunk's content (CRC checked), or the record itself."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(stream), validate_crc=True)
    if opcode == Opcode.SCHEMA:
        return [Schema.read(stream)]
    if opcode == Opcode.CHANNEL:
        return [Channel.read(stream)]
    if opcode == Opcode.MESSAGE:
        return [McapMessage.read(stream, len(body))]
    return []  # header, indexes, metadata, attachments: nothing a reader here needs


def read_record(f: IO[bytes], offset: int, size: int) -> tuple[int, bytes] | None:
    """``(opcode, body)`` of the record at ``offset``, or None if the file ends inside it."""
    f.seek(offset)
    head = f.read(HEAD.size)
    if len(head) < HEAD.size:
        return None
    opcode, length = HEAD.unpack(head)
    if offset + HEAD.size + length > size:
        return None
    return opcode, f.read(length)


def index_times(block: bytes) -> dict[int, list[int]]:
    """Stamps per channel id from a chunk's message index records (no decompression needed)."""
    times: dict[int, list[int]] = {}
    pos = 0
    while pos + HEAD.size <= len(block):
        opcode, length = HEAD.unpack_from(block, pos)
        body = block[pos + HEAD.size: pos + HEAD.size + length]
        if opcode == Opcode.MESSAGE_INDEX:
            channel_id, n = struct.unpack_from("<HI", body)
            entries = struct.iter_unpack("<QQ", body[6: 6 + n])
            times.setdefault(channel_id, []).extend(t for t, _ in entries)
        pos += HEAD.size + length
    return times


@dataclass
class Scan:
    """What a record-by-record read of a data section found, up to byte ``end``."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    loose: list[tuple[int, McapMessage]] = field(default_factory=list)  # unchunked (offset, msg)
    times: dict[int, list[int]] = field(default_factory=dict)  # channel id -> log times
    end: int = len(MAGIC)  # first byte not read
    finished: bool = False  # the data section's end record was reached: nothing is missing


def scan(f: IO[bytes], size: int) -> Scan:
    """Read the data section after the magic record by record, stopping at the data end record
    or at the first incomplete (torn) record. Raises :class:`CorruptRecordError` for a complete
    record that does not parse, or a message of an undeclared channel."""
    out = Scan()
    while (record := read_record(f, out.end, size)) is not None:
        opcode, body = record
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            out.finished = True
            break
        try:
            records = parse_body(opcode, body)
        except Exception as exc:
            raise CorruptRecordError(f"corrupt {opcode_name(opcode)} record at byte "
                                     f"{out.end}: {exc}") from exc
        stamps: dict[int, list[int]] = {}
        for r in records:
            if isinstance(r, Schema):
                out.schemas[r.id] = r
            elif isinstance(r, Channel):
                out.channels[r.id] = r
            elif isinstance(r, McapMessage):
                if r.channel_id not in out.channels:
                    raise CorruptRecordError(f"message in record at byte {out.end} refers to "
                                             f"an undeclared channel id {r.channel_id}")
                stamps.setdefault(r.channel_id, []).append(r.log_time)
                if opcode == Opcode.MESSAGE:
                    out.loose.append((out.end, r))
        for channel_id, ts in stamps.items():
            out.times.setdefault(channel_id, []).extend(ts)
        if opcode == Opcode.CHUNK and stamps:
            every = [t for ts in stamps.values() for t in ts]
            out.chunks.append(ChunkRef(out.end, min(every), max(every), frozenset(stamps)))
        out.end += HEAD.size + len(body)
    return out
