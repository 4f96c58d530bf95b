"""The player's pure logic: which recorded keys to play, under which keys, when, and how far
ahead of the pipeline.

No Zenoh session here. :func:`schedule` turns a time-ordered stream of recorded messages into
``(offset_s, key, data, time_ns)`` items, where ``offset_s`` is the wall-clock time after the
start of the pass at which the item is due and ``time_ns`` its recorded time: the sensor stamp
(``timing="sensor"``) or the recorded receive time (``timing="receive"``, MCAP ``log_time``,
which replays the late arrivals of a recorded live session). The service sleeps until each
offset and publishes.

:class:`ProgressPacer` paces a replay by the pipeline's progress instead (``--pace``): each paced
node publishes :class:`~graspstate.common.messages.Progress` (how many inputs of each key it has
handled) on ``NS/progress/<node>``, and a message of recorded time ``s`` goes out only once every
paced node has handled every message the player published, on each key the node reported, with
recorded time ``<= s - window``. It is thread-safe (progress arrives on Zenoh threads) and needs
no session, so ``graspstate demo`` uses it with its own; Zenoh's key-expression grammar decides
which published keys a reported key expression covers.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal, Protocol

from graspstate.common.messages import KEYS, NODE_KEYS, Progress, truth_key, truth_suffix

Timing = Literal["sensor", "receive"]  # as graspstate.common.recording.Timing


class Recorded(Protocol):
    """What the scheduler needs of a recorded message (``RecordingReader.messages`` yields it)."""

    # Read-only members, so frozen dataclasses (RecordedMessage) conform.
    @property
    def key(self) -> str: ...
    @property
    def stamp_ns(self) -> int: ...
    @property
    def data(self) -> bytes: ...

    def time_ns(self, timing: Timing = "sensor") -> int:
        """The stamp (``"sensor"``) or the recorded receive time (``"receive"``), ns."""
        ...


@dataclass(frozen=True, slots=True)
class PlayItem:
    """One message due ``offset_s`` seconds (wall clock) after the start of the pass."""

    offset_s: float
    key: str  # the recorded key (map it with :func:`replay_key` to publish)
    data: bytes  # the payload exactly as recorded
    time_ns: int = 0  # its recorded time (ns): stamp or receive time, as scheduled


def check_speed(speed: float) -> float:
    """``speed`` if it is a valid replay speed (finite, >= 0; 0 = as fast as possible)."""
    if not (math.isfinite(speed) and speed >= 0.0):
        raise ValueError(f"speed is {speed}, expected a finite number >= 0 (0 = no pacing)")
    return speed


def schedule(messages: Iterable[Recorded], speed: float,
             timing: Timing = "sensor") -> Iterator[PlayItem]:
    """Due times of ``messages`` (in ``timing`` order) replayed at ``speed`` x recorded time.

    With ``t_i`` message i's stamp (``timing="sensor"``) or recorded receive time
    (``"receive"``), ns: the first message is due at 0, message i at ``(t_i - t_0) / speed``
    seconds, or at 0 for every message when ``speed == 0``. A time earlier than the previous one
    (not expected from a reader in the same timing) is due at the previous time: the output never
    goes back.
    """
    check_speed(speed)
    if timing not in ("sensor", "receive"):
        raise ValueError(f"timing {timing!r} is not one of sensor, receive")
    t0_ns: int | None = None
    last = 0.0
    for m in messages:
        t = m.time_ns(timing)
        if t0_ns is None:
            t0_ns = t
        offset = 0.0 if speed == 0.0 else max(last, (t - t0_ns) * 1e-9 / speed)
        last = offset
        yield PlayItem(offset, m.key, m.data, t)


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


def is_node_key(key: str) -> bool:
    """Whether ``key`` is a service's own report (``NS/status/<node>``, ``NS/progress/<node>``,
    see ``messages.NODE_KEYS``): about the recorded session's processes, not its data."""
    chunks = key.split("/")
    return len(chunks) >= 2 and chunks[-2] in NODE_KEYS


def select_keys(
    available: Sequence[str], wanted: Sequence[str] | None, namespace: str,
    with_ground_truth: bool = False,
) -> list[str]:
    """The recorded keys to play: all of ``available`` when ``wanted`` is empty or None, else
    those matching an entry of ``wanted`` (equal to it, to ``namespace/entry``, or ending with
    ``/entry``). Truth keys (``truth/...``) are played only ``with_ground_truth``, so that a
    replay feeds the estimator nothing a real robot would not. The recorded services' status
    and progress (:func:`is_node_key`) are played only when ``wanted`` names them: replayed,
    they would pass for the live services' own (a paced player would take them as its nodes'
    progress). Raises ValueError naming an entry that matches no playable key."""
    playable = [k for k in available if with_ground_truth or truth_suffix(k) is None]
    if not wanted:
        return [k for k in playable if not is_node_key(k)]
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


# ------------------------------------------------------------------------------------ pacing
_WILDCARDS = ("*", "$")


@lru_cache(maxsize=4096)
def keys_intersect(a: str, b: str) -> bool:
    """Whether key expressions ``a`` and ``b`` share a key (Zenoh's rules: ``*``, ``**``,
    ``$*``); plain string equality when neither has a wildcard."""
    if not any(w in a or w in b for w in _WILDCARDS):
        return a == b
    import zenoh  # only the key-expression grammar: no session

    return bool(zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)))


class PaceError(RuntimeError):
    """A paced node does not keep up: it never reported, or its progress stopped. ``node`` names
    it; the text says what it has not handled."""

    def __init__(self, node: str, text: str) -> None:
        super().__init__(text)
        self.node = node


@dataclass
class _NodeProgress:
    """What one paced node has reported."""

    handled: dict[str, int] = field(default_factory=dict)  # key or key expression -> count
    patterns: tuple[str, ...] = ()  # the reported entries that are key expressions
    last_s: float | None = None  # clock time of its last Progress (None: none yet)
    base: dict[str, int] = field(default_factory=dict)  # handled[key] when first published


class ProgressPacer:
    """How far a replay may run ahead of the paced nodes (thread-safe; no Zenoh session).

    Protocol: each paced node reports :class:`~graspstate.common.messages.Progress`, whose
    ``handled`` maps a full key (or a key expression it subscribed to, reported with count 0)
    to the number of inputs of that key it has handled, done or rejected. A node *covers* a
    published key that it reported exactly or that one of its reported expressions intersects.

    Rule: a message of recorded time ``s`` (ns) may go out when, for every paced node and every
    key it covers, every message published on that key with recorded time ``<= s - window`` has
    been handled: the n-th message published on key k (counted from this pacer's first publish
    on k) is handled when ``handled[k] >= base + n``, ``base`` being the node's count for k when
    the pacer first published on k (so a node that ran before, e.g. on another recording, starts
    at zero). A node that has not reported yet blocks everything.

    Use: :meth:`wait` (or :meth:`blocked_by`) before each message, :meth:`published` right before
    putting it (before, so that its receipt cannot race the count), :meth:`on_progress` from the
    progress subscriber, :meth:`wait` with ``time_ns=None`` at the end (everything handled),
    :meth:`new_pass` between passes of a loop. Times are recorded times in ns (stamps, or
    receive times with ``--timing receive``); ``window_s`` and the timeouts are seconds (the
    window of recorded time, the timeouts of ``clock`` time, by default ``time.monotonic``).
    """

    def __init__(self, nodes: Iterable[str], window_s: float = 0.25, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        names = list(nodes)
        if not names:
            raise ValueError("pace: no node given")
        if len(set(names)) != len(names):
            raise ValueError(f"pace: node named twice in {', '.join(names)}")
        if not (math.isfinite(window_s) and window_s >= 0.0):
            raise ValueError(f"pace window is {window_s} s, expected a finite number >= 0")
        self.window_s = window_s
        self._window_ns = round(window_s * 1e9)
        self._clock = clock
        self._cond = threading.Condition()
        self._nodes = {n: _NodeProgress() for n in names}
        self._times: dict[str, list[int]] = {}  # key -> recorded times of this pass, sorted
        self._before: dict[str, int] = {}  # key -> messages published in earlier passes
        self._progress_count = 0  # Progress messages taken (wakes wait_for_progress)
        self._cancelled = False

    @property
    def nodes(self) -> tuple[str, ...]:
        """The paced nodes, as given."""
        return tuple(self._nodes)

    # --- inputs -----------------------------------------------------------------------------
    def published(self, key: str, time_ns: int) -> None:
        """Count one message put on ``key`` (the key as published, which the nodes see) with
        recorded time ``time_ns`` (ns)."""
        with self._cond:
            for node in self._nodes.values():
                if key not in node.base:
                    node.base[key] = node.handled.get(key, 0)
            times = self._times.setdefault(key, [])
            if not times or time_ns >= times[-1]:
                times.append(time_ns)
            else:
                bisect.insort(times, time_ns)

    def new_pass(self) -> None:
        """Start a new pass (recorded times begin again); what was published still counts."""
        with self._cond:
            for key, times in self._times.items():
                self._before[key] = self._before.get(key, 0) + len(times)
                times.clear()

    def on_progress(self, progress: Progress, node: str | None = None) -> bool:
        """Take a node's report (``node``: the node of the key it came on; default
        ``progress.node``). Counts never go back (a late duplicate changes nothing). False if
        the node is not paced here (ignored)."""
        name = node if node is not None else progress.node
        with self._cond:
            state = self._nodes.get(name)
            if state is None:
                return False
            for key, count in progress.handled.items():
                if count > state.handled.get(key, -1):
                    state.handled[key] = count
            state.patterns = tuple(k for k in state.handled if any(w in k for w in _WILDCARDS))
            state.last_s = self._clock()
            self._progress_count += 1
            self._cond.notify_all()
        return True

    def cancel(self) -> None:
        """Make every :meth:`wait` return False now and from now on (e.g. on SIGINT)."""
        with self._cond:
            self._cancelled = True
            self._cond.notify_all()

    # --- queries ----------------------------------------------------------------------------
    def unreported(self) -> list[str]:
        """The paced nodes that have not reported yet."""
        with self._cond:
            return [n for n, s in self._nodes.items() if s.last_s is None]

    def _covers(self, state: _NodeProgress, key: str) -> bool:
        return key in state.handled or any(keys_intersect(p, key) for p in state.patterns)

    def _owed(self, key: str, upto_ns: int | None) -> int:
        """Messages published on ``key`` with recorded time ``<= upto_ns`` (None: all)."""
        times = self._times.get(key, [])
        n = len(times) if upto_ns is None else bisect.bisect_right(times, upto_ns)
        return self._before.get(key, 0) + n

    def _pending(self, state: _NodeProgress, upto_ns: int | None) -> dict[str, tuple[int, int]]:
        out = {}
        for key in self._times:
            if not self._covers(state, key):
                continue
            owed = self._owed(key, upto_ns)
            done = state.handled.get(key, 0) - state.base.get(key, 0)
            if done < owed:
                out[key] = (done, owed)
        return out

    def _upto(self, time_ns: int | None) -> int | None:
        return None if time_ns is None else time_ns - self._window_ns

    def _blocked(self, time_ns: int | None) -> list[str]:
        upto = self._upto(time_ns)
        return [n for n, s in self._nodes.items()
                if s.last_s is None or self._pending(s, upto)]

    def blocked_by(self, time_ns: int | None) -> list[str] | None:
        """The nodes that keep a message of recorded time ``time_ns`` (ns; None: the end, i.e.
        everything published must be handled) from going out, or None when it may go."""
        with self._cond:
            return self._blocked(time_ns) or None

    def clear_until(self) -> int | None:
        """The latest recorded time (ns) that may go out now without waiting, given what was
        published so far: the earliest first-unhandled message over the nodes and the keys
        they cover, plus the window, less 1 ns. None when nothing is unhandled; a very negative
        time while a node has not reported. A replay calls :meth:`wait` only for messages
        after it, which saves the check per message."""
        bound: int | None = None
        with self._cond:
            for state in self._nodes.values():
                if state.last_s is None:
                    return -(1 << 62)
                for key, times in self._times.items():
                    if not self._covers(state, key):
                        continue
                    done = state.handled.get(key, 0) - state.base.get(key, 0)
                    first = done - self._before.get(key, 0)  # first unhandled of this pass
                    if first < 0:
                        return -(1 << 62)
                    if first < len(times):
                        u = times[first] + self._window_ns - 1
                        bound = u if bound is None else min(bound, u)
        return bound

    def pending(self, node: str, time_ns: int | None = None) -> dict[str, tuple[int, int]]:
        """What ``node`` still has to handle before a message of recorded time ``time_ns`` may
        go out: key -> (handled, published up to ``time_ns - window``); counts from the pacer's
        first publish on the key."""
        with self._cond:
            return self._pending(self._nodes[node], self._upto(time_ns))

    def describe(self, node: str, time_ns: int | None = None) -> str:
        """``pending`` as text: ``KEY: handled H of N`` per key, or that the node never
        reported."""
        with self._cond:
            state = self._nodes[node]
            if state.last_s is None:
                return "no Progress yet"
            pending = self._pending(state, self._upto(time_ns))
        return "; ".join(f"{k}: handled {h} of {n}" for k, (h, n) in sorted(pending.items()))

    # --- waiting ----------------------------------------------------------------------------
    def wait_for_progress(self, timeout_s: float) -> bool:
        """Block until the next Progress is taken (or :meth:`cancel`), at most ``timeout_s`` s;
        True if one came."""
        with self._cond:
            seen = self._progress_count
            return self._cond.wait_for(
                lambda: self._progress_count != seen or self._cancelled, timeout_s) and (
                    not self._cancelled)

    def wait(self, time_ns: int | None, *, first_timeout_s: float, stall_timeout_s: float,
             stop: Callable[[], bool] | None = None, poll_s: float = 0.1) -> bool:
        """Block until a message of recorded time ``time_ns`` (ns; None: the end) may go out.

        True when it may; False when ``stop()`` turned true (checked every ``poll_s`` s, so a
        signal handler that sets a flag stops the wait promptly) or :meth:`cancel` was called.
        Raises :class:`PaceError` when a node that blocks it has not reported within
        ``first_timeout_s`` s of this call, or has sent no Progress for ``stall_timeout_s`` s
        (counted from this call at the earliest)."""
        start = self._clock()
        with self._cond:
            while True:
                blocked = self._blocked(time_ns)
                if not blocked:
                    return True
                if self._cancelled or (stop is not None and stop()):
                    return False
                now = self._clock()
                for name in blocked:
                    state = self._nodes[name]
                    if state.last_s is None:
                        if now - start >= first_timeout_s:
                            raise PaceError(name, f"node `{name}` sent no Progress in "
                                                  f"{first_timeout_s:.1f} s")
                    elif now - max(state.last_s, start) >= stall_timeout_s:
                        pending = self._pending(state, self._upto(time_ns))
                        raise PaceError(name, (
                            f"node `{name}` made no progress for {stall_timeout_s:.1f} s; not "
                            "handled yet: " + "; ".join(
                                f"{k}: handled {h} of {n}" for k, (h, n) in sorted(
                                    pending.items()))))
                self._cond.wait(poll_s)
