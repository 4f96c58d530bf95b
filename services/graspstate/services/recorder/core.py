"""The recorder's pure logic: check each payload, stamp it, hand it to a writer thread.

No Zenoh here. :class:`SampleRecorder` receives ``(key, payload, receive time)`` from any thread
(:meth:`SampleRecorder.submit` only enqueues, so a Zenoh callback never waits for the disk), and
one writer thread checks and writes them in arrival order:

1. a key with a known message type (``messages.type_for_key``) is decoded strictly as that type;
   a key without one only needs a msgpack map with an integer ``stamp_ns``;
2. a payload that fails is counted and not written; the first failure on a key is logged, later
   ones only counted;
3. a good payload is written unchanged, with its own ``stamp_ns`` as MCAP ``publish_time`` and
   its receive time (ns, the recorder host's wall clock, ``time.time_ns()``, taken by the caller
   when the sample arrived, else at :meth:`~SampleRecorder.submit`) as MCAP ``log_time``.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, cast

import msgspec

from graspstate.common.log import get_logger
from graspstate.common.messages import Message, MessageError, decode, type_for_key

log = get_logger("recorder")


class RawWriter(Protocol):
    """What the recorder needs of ``RecordingWriter``."""

    def write_raw(self, key: str, data: bytes, stamp_ns: int,
                  kind: type[Message] | None = None, *,
                  receive_ns: int | None = None) -> None: ...

    def close(self) -> None: ...


class _Stamped(msgspec.Struct):
    """Only the ``stamp_ns`` of a payload; msgspec skips every other field without building it."""

    stamp_ns: int


_stamp_decoder = msgspec.msgpack.Decoder(_Stamped)
_MAX_STAMP_NS = 1 << 63  # MCAP log times are uint64; the reader keeps them below 2**63


def read_stamp_ns(data: bytes) -> int:
    """``stamp_ns`` of a msgpack map payload (ns); raises MessageError if there is none."""
    try:
        stamp = _stamp_decoder.decode(data).stamp_ns
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"payload: {exc}") from None
    return stamp


def check_payload(key: str, data: bytes) -> tuple[int, type[Message] | None]:
    """``(stamp_ns, message type or None)`` of a payload on ``key``; raises MessageError when it
    is not a valid message for the key (see the module docstring, step 1)."""
    try:
        kind: type[Message] | None = type_for_key(key)
    except MessageError:
        kind = None
    stamp_ns = read_stamp_ns(data) if kind is None else decode(kind, data).stamp_ns
    if not 0 <= stamp_ns < _MAX_STAMP_NS:
        raise MessageError(f"payload: `stamp_ns` is {stamp_ns}, expected in [0, 2**63)")
    return stamp_ns, kind


@dataclass
class RecorderStats:
    """Counts per key: ``written``, ``invalid`` (checked and rejected); ``dropped``: payloads that
    arrived after :meth:`SampleRecorder.close` began or after a write failed (not written)."""

    written: Counter[str] = field(default_factory=Counter)
    invalid: Counter[str] = field(default_factory=Counter)
    dropped: int = 0

    def summary(self) -> str:
        bad = ", ".join(f"{k}: {n}" for k, n in sorted(self.invalid.items())) or "none"
        return (f"wrote {sum(self.written.values())} messages on {len(self.written)} keys; "
                f"skipped {sum(self.invalid.values())} invalid ({bad}); {self.dropped} dropped")

    def as_dict(self) -> dict[str, object]:
        """A JSON-able copy: ``{"written": {key: n}, "invalid": {key: n}, "dropped": n}``."""
        return {"written": dict(self.written), "invalid": dict(self.invalid),
                "dropped": self.dropped}


_STOP = object()  # queue sentinel: everything before it is written, then the thread ends


class SampleRecorder:
    """Checks and writes submitted payloads on its own thread; :meth:`close` drains and closes.

    Invariant of the queue: items are ``(key, data, receive_ns)`` in arrival order, ``_STOP``
    last.
    ``_lock`` guards ``_stats`` (updated by the writer and by :meth:`submit`, read by anyone).
    """

    def __init__(self, writer: RawWriter, on_error: Callable[[], None] | None = None) -> None:
        """``on_error`` is called (on the writer thread) if writing fails for good."""
        self._writer = writer
        self._on_error = on_error
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._closing = threading.Event()
        self._lock = threading.Lock()
        self._stats = RecorderStats()
        self.error: BaseException | None = None  # a writer failure (e.g. disk full), if any
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    def submit(self, key: str, data: bytes, receive_ns: int | None = None) -> None:
        """Queue one payload received at ``receive_ns`` (ns since the epoch, wall clock; None:
        now). Never blocks on the disk; safe from any thread."""
        if receive_ns is None:
            receive_ns = time.time_ns()
        if self._closing.is_set() or self.error is not None:
            with self._lock:
                self._stats.dropped += 1
            return
        self._queue.put((key, data, receive_ns))

    def stats(self) -> RecorderStats:
        """A consistent copy of the counts so far."""
        with self._lock:
            return RecorderStats(Counter(self._stats.written), Counter(self._stats.invalid),
                                 self._stats.dropped)

    def close(self, timeout_s: float | None = None) -> RecorderStats:
        """Write everything queued so far, close the writer (MCAP summary), return the counts."""
        self._closing.set()
        self._queue.put(_STOP)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("writer thread did not finish in %s s; the file may lack its summary",
                      timeout_s)
        return self.stats()

    def _run(self) -> None:
        try:
            while (item := self._queue.get()) is not _STOP:
                key, data, receive_ns = cast(tuple[str, bytes, int], item)
                self._write(key, data, receive_ns)
        except BaseException as exc:  # keep the process alive; the service reports it at exit
            self.error = exc
            log.exception("writing the recording failed; no more messages are written")
            if self._on_error is not None:
                self._on_error()
        finally:
            try:
                self._writer.close()
            except Exception as exc:
                self.error = self.error or exc
                log.exception("closing the recording failed")

    def _write(self, key: str, data: bytes, receive_ns: int) -> None:
        try:
            stamp_ns, kind = check_payload(key, data)
            self._writer.write_raw(key, data, stamp_ns, kind, receive_ns=receive_ns)
        except MessageError as exc:  # includes the writer's per-message RecordedMessageError
            with self._lock:
                first = not self._stats.invalid[key]
                self._stats.invalid[key] += 1
            if first:
                log.warning("%s: invalid payload (%d bytes), not recorded: %s "
                            "(further ones on this key are only counted)", key, len(data), exc)
            return
        with self._lock:
            self._stats.written[key] += 1
