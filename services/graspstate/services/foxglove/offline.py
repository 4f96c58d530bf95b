"""A recording and its estimates as one time-ordered stream, for ``graspstate export --foxglove``
and the snapshot: the offline side of the Foxglove bridge (files, no Zenoh, no server).

Estimates come from the recording itself (channels ``NS/eval/<mode>/estimate``, as
``graspstate eval --record`` writes them, or ``NS/fusion/estimate``), from a separate
``eval --record`` file, or from the in-process evaluation
(:func:`graspstate.common.evaluation.evaluate_recording` with a sink).
Times are the messages' ``stamp_ns`` (robot clock, ns).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec

from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import estimate_key, evaluate_recording, find_key
from graspstate.common.messages import GraspEstimate, Message, decode
from graspstate.common.recording import RecordedMessage, RecordingError, RecordingReader
from graspstate.services.foxglove.core import message_type

Estimates = list[tuple[str, GraspEstimate]]  # (key NS/eval/<mode>/estimate, estimate)


@dataclass(frozen=True)
class Item:
    """One message of the merged stream: its stamp (ns), key and decoded message."""

    stamp_ns: int
    key: str
    message: Message


def estimate_keys(reader: RecordingReader) -> list[str]:
    """The keys of ``reader`` that carry estimates: ``NS/eval/<mode>/estimate`` (``eval
    --record``) and ``NS/fusion/estimate`` (a recorded live pipeline)."""
    return [c.key for c in reader.channels() if message_type(c.key) is GraspEstimate]


def end_ns(reader: RecordingReader, duration_s: float | None) -> int | None:
    """The end of the first ``duration_s`` seconds of joint states (None: the whole file), the
    same cut :func:`evaluate_recording` makes."""
    if duration_s is None:
        return None
    channels = {c.key: c for c in reader.channels()}
    js_key = find_key(list(channels), "hand/joint_state", reader.path)
    return channels[js_key].first_ns + round(duration_s * 1e9)


def _estimate_keys_of(reader: RecordingReader, path: Path | str) -> list[str]:
    keys = estimate_keys(reader)
    if not keys:
        raise RecordingError(f"{path}: no estimate channels (NS/eval/<mode>/estimate, "
                             "NS/fusion/estimate)")
    return keys


def read_estimates(path: Path | str, end: int | None = None) -> Estimates:
    """The estimates recorded in ``path`` (an ``eval --record`` output or a recording with
    estimate channels), in time order, up to ``end`` ns; RecordingError when it has none."""
    reader = RecordingReader(path)
    keys = _estimate_keys_of(reader, path)
    out: Estimates = []
    for rec in reader.messages(keys=keys, end_ns=end):
        if isinstance(rec.message, GraspEstimate):
            out.append((rec.key, rec.message))
    return out


def run_estimates(path: Path | str, modes: Sequence[Mode], config: EkfConfig | None = None,
                  duration_s: float | None = None, namespace: str = "graspstate") -> Estimates:
    """Every mode's estimates over ``path`` from the in-process evaluation, in time order."""
    out: Estimates = []
    keys = {m: estimate_key(m, namespace) for m in modes}
    evaluate_recording(path, modes, config, duration_s=duration_s,
                       sink=lambda mode, est: out.append((keys[mode], est)))
    return out


def merged(path: Path | str, estimates: Estimates, end: int | None = None,
           skip: Callable[[str], bool] | None = None) -> Iterator[Item]:
    """The messages of ``path`` of known types (up to ``end`` ns; keys for which ``skip`` is
    true left out) merged in time with ``estimates``; at equal stamps the recording's come
    first, so the truth at ``t`` is there when the estimate at ``t`` is scored."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()
            if message_type(c.key) is not None and not (skip is not None and skip(c.key))]
    recorded = (Item(r.stamp_ns, r.key, r.message) for r in reader.messages(keys=keys, end_ns=end)
                if r.message is not None)
    ests = (Item(e.stamp_ns, k, e) for k, e in estimates if end is None or e.stamp_ns <= end)
    return heapq.merge(recorded, ests, key=lambda it: it.stamp_ns)


class _EstimateMode(msgspec.Struct):
    """The one field of a GraspEstimate that the scans below read of every estimate."""

    mode: str


_mode_of = msgspec.msgpack.Decoder(_EstimateMode)


def _last_of_each(reader: RecordingReader, keys: list[str],
                  end: int | None) -> dict[tuple[str, str], RecordedMessage]:
    """The last record up to ``end`` ns of each key and, on an estimate key, of each mode on it
    (the mode is ``""`` for other keys), in the order in which each first appears."""
    last: dict[tuple[str, str], RecordedMessage] = {}
    for rec in reader.messages(keys=keys, end_ns=end, decode=False):
        mode = ""
        if message_type(rec.key) is GraspEstimate:
            try:
                mode = _mode_of.decode(rec.data).mode
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                raise RecordingError(f"{reader.path}: key `{rec.key}` at {rec.stamp_ns} ns: "
                                     f"{exc}") from None
        # time order, equal times in file order: the last one wins; a dict keeps the place of
        # the first insertion
        last[(rec.key, mode)] = rec
    return last


def _decoded(path: Path | str, rec: RecordedMessage) -> Message:
    kind = message_type(rec.key)
    assert kind is not None
    try:
        return decode(kind, rec.data)
    except ValueError as exc:
        raise RecordingError(f"{path}: key `{rec.key}` at {rec.stamp_ns} ns: {exc}") from None


def latest_recorded(path: Path | str, end: int | None = None) -> list[Item]:
    """The last message up to ``end`` ns of each key of known type of ``path`` (of each mode, on
    an estimate key): the messages in time order, then the estimates in the order in which their
    modes first appear. Fed to a Bridge, they leave its latest-state fields (estimates per mode,
    truth, cameras, joints, models) as :func:`merged` would, decoding one message per key."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels() if message_type(c.key) is not None]
    last = _last_of_each(reader, keys, end)
    others = sorted((r for (_, mode), r in last.items() if not mode), key=lambda r: r.stamp_ns)
    ests = [r for (_, mode), r in last.items() if mode]
    return [Item(r.stamp_ns, r.key, _decoded(path, r)) for r in [*others, *ests]]


def latest_estimates(estimates: Iterable[tuple[str, GraspEstimate]]) -> Estimates:
    """The last estimate of each (key, mode) of a time-ordered stream, in the order in which the
    modes first appear (the order in which a Bridge fed the whole stream lists them)."""
    last: dict[tuple[str, str], tuple[str, GraspEstimate]] = {}
    for key, est in estimates:
        last[(key, est.mode)] = (key, est)
    return list(last.values())


def read_latest_estimates(path: Path | str, end: int | None = None) -> Estimates:
    """:func:`latest_estimates` of :func:`read_estimates` (same arguments, same errors), decoding
    in full only the estimates it returns."""
    reader = RecordingReader(path)
    keys = _estimate_keys_of(reader, path)
    out: Estimates = []
    for rec in _last_of_each(reader, keys, end).values():
        est = _decoded(path, rec)
        assert isinstance(est, GraspEstimate)
        out.append((rec.key, est))
    return out


__all__ = ["Estimates", "Item", "end_ns", "estimate_keys", "latest_estimates", "latest_recorded",
           "merged", "read_estimates", "read_latest_estimates", "run_estimates"]
