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
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import estimate_key, evaluate_recording, find_key
from graspstate.common.messages import GraspEstimate, Message
from graspstate.common.recording import RecordingError, RecordingReader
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


def read_estimates(path: Path | str, end: int | None = None) -> Estimates:
    """The estimates recorded in ``path`` (an ``eval --record`` output or a recording with
    estimate channels), in time order, up to ``end`` ns; RecordingError when it has none."""
    reader = RecordingReader(path)
    keys = estimate_keys(reader)
    if not keys:
        raise RecordingError(f"{path}: no estimate channels (NS/eval/<mode>/estimate, "
                             "NS/fusion/estimate)")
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


__all__ = ["Estimates", "Item", "end_ns", "estimate_keys", "merged", "read_estimates",
           "run_estimates"]
