"""The player's pure logic: which recorded keys to play, under which keys, and when.

No Zenoh and no clock here: :func:`schedule` turns a time-ordered stream of recorded messages
into ``(offset_s, key, data)`` items, where ``offset_s`` is the wall-clock time after the start of
the pass at which the item is due. The service sleeps until each offset and publishes.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

from graspstate.common.messages import KEYS, truth_key, truth_suffix


class Recorded(Protocol):
    """What the scheduler needs of a recorded message (``RecordingReader.messages`` yields it)."""

    # Read-only members, so frozen dataclasses (RecordedMessage) conform.
    @property
    def key(self) -> str: ...
    @property
    def stamp_ns(self) -> int: ...
    @property
    def data(self) -> bytes: ...


@dataclass(frozen=True, slots=True)
class PlayItem:
    """One message due ``offset_s`` seconds (wall clock) after the start of the pass."""

    offset_s: float
    key: str  # the recorded key (map it with :func:`replay_key` to publish)
    data: bytes  # the payload exactly as recorded


def check_speed(speed: float) -> float:
    """``speed`` if it is a valid replay speed (finite, >= 0; 0 = as fast as possible)."""
    if not (math.isfinite(speed) and speed >= 0.0):
        raise ValueError(f"speed is {speed}, expected a finite number >= 0 (0 = no pacing)")
    return speed


def schedule(messages: Iterable[Recorded], speed: float) -> Iterator[PlayItem]:
    """Due times of ``messages`` (time order) replayed at ``speed`` x recorded time.

    The first message is due at 0; message i at ``(stamp_i - stamp_0) / speed`` seconds, or at 0
    for every message when ``speed == 0``. A stamp earlier than the previous one (not expected
    from a time-ordered reader) is due at the previous time: the output never goes back.
    """
    check_speed(speed)
    t0_ns: int | None = None
    last = 0.0
    for m in messages:
        if t0_ns is None:
            t0_ns = m.stamp_ns
        offset = 0.0 if speed == 0.0 else max(last, (m.stamp_ns - t0_ns) * 1e-9 / speed)
        last = offset
        yield PlayItem(offset, m.key, m.data)


def replay_key(recorded_key: str, namespace: str) -> str:
    """The key to publish a recorded key on.

    A key whose end is one of the known message keys (``hand/joint_state``, ...) is published
    under ``namespace``, whatever namespace it was recorded under (or none); a truth key
    (``truth/<ns>/ground_truth``) under ``truth/<namespace>/``; any other key as recorded.
    """
    truth = truth_suffix(recorded_key)
    if truth is not None:
        return truth_key(namespace, truth)
    for suffix in KEYS:
        if recorded_key == suffix or recorded_key.endswith("/" + suffix):
            return f"{namespace}/{suffix}"
    return recorded_key


def select_keys(
    available: Sequence[str], wanted: Sequence[str] | None, namespace: str,
    with_ground_truth: bool = False,
) -> list[str]:
    """The recorded keys to play: all of ``available`` when ``wanted`` is empty or None, else
    those matching an entry of ``wanted`` (equal to it, to ``namespace/entry``, or ending with
    ``/entry``). Truth keys (``truth/...``) are played only ``with_ground_truth``, so that a
    replay feeds the estimator nothing a real robot would not. Raises ValueError naming an entry
    that matches no playable key."""
    playable = [k for k in available if with_ground_truth or truth_suffix(k) is None]
    if not wanted:
        return playable
    chosen: list[str] = []
    for entry in wanted:
        hits = [k for k in playable
                if k in (entry, f"{namespace}/{entry}") or k.endswith("/" + entry)]
        if not hits:
            hidden = "" if with_ground_truth else " (truth keys need --with-ground-truth)"
            raise ValueError(f"--keys: `{entry}` matches no key of the recording{hidden} "
                             f"(keys: {', '.join(playable) or 'none'})")
        chosen.extend(k for k in hits if k not in chosen)
    return [k for k in available if k in chosen]  # recording order, no duplicates
