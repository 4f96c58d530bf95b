"""The thin Zenoh shell every pipeline service (kinematics, torque, vision, fusion, sim) runs in.

A service's core is plain Python over numpy arrays; this module gives it a process around it:

- one session from the transport flags (:mod:`graspstate.common.transport`), closed on exit;
- an input queue: subscriber callbacks (Zenoh threads) only copy the payload and its receive
  time into the queue, and the service's main thread handles the inputs one by one, in arrival
  order, so a core never runs on two threads at once;
- counters (:class:`Counters`): inputs per key, outputs per key, rejected inputs per reason,
  handling latency (receipt to output), published once a second as a
  :class:`~graspstate.common.messages.ServiceStatus` on ``NS/status/<node>``;
- progress: after every 16 handled inputs and whenever the input queue runs dry (and with every
  status, for a pacer that came later), a
  :class:`~graspstate.common.messages.Progress` on ``NS/progress/<node>``: the inputs handled
  per key, every subscribed key listed from the start (the player paces a replay on it, see
  ``graspstate.services.player``);
- the liveliness token ``NS/health/<node>``, declared last (after every subscriber, queryable and
  publisher), and SIGINT/SIGTERM handling: the loop ends, the session closes, exit 0.

Outline of a service's ``run``::

    shell = ServiceShell(args, "torque")          # raises ShellError: one line, exit 2
    with shell:
        shell.queryable("torque/query", answer)   # or shell.subscribe(...) + shell.inputs()
        shell.serve()                             # token, status, until SIGINT/SIGTERM

Node names: ``--node`` (default: the service name) names the status, progress and health keys,
so that two nodes of one service (e.g. a fusion per mode) run side by side.
"""

from __future__ import annotations

import argparse
import os
import queue
import socket
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import zenoh

from graspstate.common import messages, realtime, transport
from graspstate.common.log import get_logger

log = get_logger("shell")
SWITCH_INTERVAL_S = 0.0005
PROGRESS_EVERY = 16  # inputs handled between two Progress reports while inputs keep coming


class ShellError(RuntimeError):
    """The service cannot start (bad flags, the session does not open); one line, exit 2."""


def add_node_arguments(parser: argparse.ArgumentParser, service: str) -> None:
    """The flags every pipeline service has besides the transport ones."""
    group = parser.add_argument_group("node")
    group.add_argument("--node", default=service, metavar="ID",
                       help="node id: names the NS/status, NS/progress and NS/health keys "
                            "(default: %(default)s)")
    group.add_argument("--host-name", default=socket.gethostname(), metavar="NAME",
                       help="host name reported in the status (launch passes its --host)")
    group.add_argument("--status-period", type=float, default=1.0, metavar="S",
                       help="seconds between two status messages (default: %(default)s)")


def add_key_arguments(parser: argparse.ArgumentParser, inputs: dict[str, str],
                      outputs: dict[str, str]) -> None:
    """``--input-NAME KEY`` and ``--output-NAME KEY`` flags (keys below the namespace)."""
    group = parser.add_argument_group("keys (below the namespace)")
    for kind, keys in (("input", inputs), ("output", outputs)):
        for name, default in keys.items():
            group.add_argument(f"--{kind}-{name.replace('_', '-')}", default=default,
                               metavar="KEY", help=f"{kind} {name} (default: %(default)s)")


@dataclass(frozen=True, slots=True)
class _HeldQuery:
    """A query :meth:`ServiceShell.queryable` holds until ``ready(payload)`` or ``deadline``
    (``time.perf_counter`` s)."""

    key: str
    query: zenoh.Query
    payload: bytes
    t_recv: float
    deadline: float
    answer: Callable[[bytes], bytes]
    ready: Callable[[bytes], bool]
    lock: threading.Lock


@dataclass(frozen=True, slots=True)
class Input:
    """One received sample: full key, payload bytes, receive time (``time.perf_counter`` s)."""

    key: str
    data: bytes
    t_recv: float


class Counters:
    """What a service counts (thread-safe): inputs and outputs per key, rejections per reason,
    and the latencies (s) of the last ``window_s`` seconds."""

    def __init__(self, window_s: float = 1.0) -> None:
        self._lock = threading.Lock()
        self.received: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.window_s = window_s
        self._latency: deque[tuple[float, float]] = deque()  # (t_done, latency_s)
        self._inputs: deque[float] = deque()  # receive times, for the rate

    def receive(self, key: str, t_recv: float) -> None:
        with self._lock:
            self.received[key] += 1
            self._inputs.append(t_recv)

    def send(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.sent[key] += n

    def reject(self, reason: str) -> None:
        with self._lock:
            self.rejected[reason] += 1

    def latency(self, seconds: float, now: float | None = None) -> None:
        with self._lock:
            self._latency.append((time.perf_counter() if now is None else now, seconds))

    def window(self, now: float | None = None) -> tuple[float, float, float]:
        """Latency median and p99 (ms, NaN-free: 0 when nothing was handled) and input rate (Hz)
        over the last ``window_s`` seconds."""
        now = time.perf_counter() if now is None else now
        with self._lock:
            while self._latency and self._latency[0][0] < now - self.window_s:
                self._latency.popleft()
            while self._inputs and self._inputs[0] < now - self.window_s:
                self._inputs.popleft()
            lat = np.array([v for _, v in self._latency])
            rate = len(self._inputs) / self.window_s
        if len(lat) == 0:
            return 0.0, 0.0, rate
        return float(np.median(lat) * 1e3), float(np.percentile(lat, 99) * 1e3), rate

    def snapshot(self) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
        with self._lock:
            return dict(self.received), dict(self.sent), dict(self.rejected)


class ServiceShell:
    """Session, input queue, counters, status, progress and health token of one service."""

    def __init__(self, args: argparse.Namespace, service: str) -> None:
        self.args = args
        self.service = service
        self.node = getattr(args, "node", service) or service
        self.host = getattr(args, "host_name", "") or socket.gethostname()
        self.namespace = args.namespace
        self.status_period_s = float(getattr(args, "status_period", 1.0))
        if not self.status_period_s > 0:
            raise ShellError(f"--status-period is {self.status_period_s}, expected > 0")
        try:
            transport.check_key(transport.key(self.namespace, f"status/{self.node}"))
        except transport.InvalidKeyError as exc:
            raise ShellError(f"--node {self.node!r}: {exc}") from None
        self.counters = Counters()
        self.flag = transport.ShutdownFlag()
        self.state = "starting"
        self._queue: queue.SimpleQueue[Input] = queue.SimpleQueue()
        self._handled: Counter[str] = Counter()
        self._last_stamp = 0
        self._unreported = 0
        self._progress_lock = threading.Lock()
        self._held: list[_HeldQuery] = []  # queries waiting for their ready test (queryable)
        self._held_lock = threading.Lock()
        self._declared: list[object] = []
        self._session: zenoh.Session | None = None
        self._started = time.monotonic()

    # --- lifetime ---------------------------------------------------------------------------
    def __enter__(self) -> ServiceShell:
        # Zenoh's threads hand samples over through Python callbacks, which wait for the GIL
        # while the main thread computes; at the default 5 ms switch interval that wait alone
        # would exceed the latency budget.
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.flag.install()
        try:
            self._session = transport.open_session(self.args)
        except zenoh.ZError as exc:
            raise ShellError(transport.session_error(self.args, exc)) from None
        self._status_pub = self.publisher(f"status/{self.node}")
        self._progress_pub = self.publisher(f"progress/{self.node}", block=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.state = "stopping"
        if self._session is not None:
            self._drop_held("the service is stopping")
            try:
                self._publish_status()
            except zenoh.ZError:
                pass
            self._session.close()  # undeclares everything, the token included
            self._session = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("the shell is not entered")
        return self._session

    def key(self, suffix: str) -> str:
        """``NS/suffix``, checked."""
        return transport.key(self.namespace, suffix)

    # --- declarations -----------------------------------------------------------------------
    def publisher(self, suffix: str, *, block: bool = False) -> zenoh.Publisher:
        pub = transport.declare_publisher(self.session, self.key(suffix), block=block)
        self._declared.append(pub)
        return pub

    def subscribe(self, pattern: str) -> None:
        """Queue every sample on ``pattern`` (below the namespace unless it starts with it, or a
        ``truth/...`` key) for :meth:`inputs`."""
        full = pattern if pattern.startswith(messages.TRUTH_ROOT + "/") else (
            transport.key_pattern(self.namespace, pattern))

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                t = time.perf_counter()
                key = str(sample.key_expr)
                self.counters.receive(key, t)
                self._queue.put(Input(key, sample.payload.to_bytes(), t))

        self._declared.append(self.session.declare_subscriber(full, on_sample))
        self._handled.setdefault(full, 0)  # reported from the start: a pacer knows the key

    def post(self, key: str, data: bytes = b"") -> None:
        """Queue an event of the service's own (e.g. a worker thread's result is ready) for
        :meth:`inputs`, in order with the samples; not counted as received. ``key`` must not be
        a subscribed key (use one outside the namespace, e.g. starting with ``@``)."""
        self._queue.put(Input(key, data, time.perf_counter()))

    def queryable(self, suffix: str, answer: Callable[[bytes], bytes], *,
                  ready: Callable[[bytes], bool] | None = None, max_wait_s: float = 1.0) -> None:
        """Answer queries on ``NS/suffix``: ``answer(request payload) -> reply payload``, run on
        the Zenoh thread (the answers are pure functions of the request). An exception in
        ``answer`` becomes an error reply naming it (counted), never a crash.

        With ``ready``, a query for which ``ready(payload)`` is false is held and answered by
        :meth:`answer_held` (the main thread's, after an input) once it is ready, or after
        ``max_wait_s`` as it stands then (counted under ``rejected`` as ``query_not_ready``)."""
        full = self.key(suffix)
        lock = threading.Lock()  # a core owns workspaces: one answer at a time
        if max_wait_s <= 0.0:
            ready = None  # nothing to wait for

        def on_query(query: zenoh.Query) -> None:
            t = time.perf_counter()
            self.counters.receive(full, t)
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                # the check and the hold under one lock with answer_held's pass: an input
                # handled between the two cannot leave a ready query waiting
                with self._held_lock:
                    if ready is not None and not ready(payload):
                        self._held.append(_HeldQuery(full, query, payload, t, t + max_wait_s,
                                                     answer, ready, lock))
                        return
                with lock:
                    reply = answer(payload)
            except (ValueError, messages.MessageError) as exc:
                self._reply_error(full, query, exc)
                return
            self._reply(full, query, reply, t)

        self._declared.append(self.session.declare_queryable(full, on_query))

    def answer_held(self, now: float | None = None) -> None:
        """Answer the held queries that are ready now, or waited ``max_wait_s`` (main thread;
        see :meth:`queryable`)."""
        now = time.perf_counter() if now is None else now
        with self._held_lock:
            keep: list[_HeldQuery] = []
            remaining = list(self._held)
            try:
                while remaining:
                    h = remaining.pop(0)
                    try:
                        late = now >= h.deadline
                        if not late and not h.ready(h.payload):
                            keep.append(h)
                            continue
                        with h.lock:
                            reply = h.answer(h.payload)
                    except Exception as exc:  # one query's error, not the loop's
                        self._reply_error(h.key, h.query, exc)
                    else:
                        if late:
                            self.counters.reject("query_not_ready")
                            log.warning("%s: answered after %.2f s without waiting further",
                                        h.key, now - h.t_recv)
                        self._reply(h.key, h.query, reply, h.t_recv)
                    h.query.drop()  # the final reply: the querier stops waiting
            finally:  # a reply that failed (the session closing) loses only its own query
                self._held = keep + remaining

    def _drop_held(self, reason: str) -> None:
        """Answer every held query with an error (the service is stopping)."""
        with self._held_lock:
            for h in self._held:
                try:
                    h.query.reply_err(reason)
                    h.query.drop()
                except zenoh.ZError:
                    pass
            self._held = []

    @property
    def held_queries(self) -> int:
        """Queries held by :meth:`queryable`'s ``ready`` test."""
        return len(self._held)

    def _reply(self, key: str, query: zenoh.Query, reply: bytes, t_recv: float) -> None:
        query.reply(key, reply, encoding=transport.ENCODING)
        self.counters.send(key)
        self.counters.latency(time.perf_counter() - t_recv)

    def _reply_error(self, key: str, query: zenoh.Query, exc: Exception) -> None:
        self.counters.reject(type(exc).__name__)
        log.warning("%s: bad query: %s", key, exc)
        query.reply_err(str(exc))

    # --- the loop ---------------------------------------------------------------------------
    def inputs(self, poll_s: float = 0.1,
               idle: Callable[[], None] | None = None) -> Iterator[Input]:
        """The queued inputs in arrival order, until shutdown (declares the token first);
        ``idle()`` runs on the main thread every ``poll_s`` without input."""
        with self._serving():
            while not self.flag.is_set():
                try:
                    item = self._queue.get(timeout=poll_s)
                except queue.Empty:
                    if idle is not None:
                        idle()
                    continue
                yield item

    def serve(self) -> None:
        """Hold the token and publish the status until shutdown (for queryable-only services)."""
        with self._serving():
            transport.wait_for_shutdown(self.flag)

    def _serving(self) -> _Serving:
        return _Serving(self)

    def queue_depth(self) -> int:
        return self._queue.qsize()

    def handled(self, item: Input, stamp_ns: int, *, rejected: str | None = None) -> None:
        """Count ``item`` as handled (with its latency, or as rejected for ``rejected``) and
        publish the progress."""
        if rejected is not None:
            self.counters.reject(rejected)
        else:
            self.counters.latency(time.perf_counter() - item.t_recv)
        with self._progress_lock:
            self._handled[item.key] += 1
            self._last_stamp = max(0, int(stamp_ns))
            self._unreported += 1
            # Every PROGRESS_EVERY inputs, and whenever the queue runs dry (so the last count
            # always goes out at once): a pacer needs no more, and a report costs ~20 us.
            if self._unreported >= PROGRESS_EVERY or self._queue.empty():
                self._publish_progress()

    def _publish_progress(self) -> None:
        self._unreported = 0
        self._progress_pub.put(messages.encode(messages.Progress(
            stamp_ns=self._last_stamp, node=self.node, handled=dict(self._handled))))

    def publish(self, pub: zenoh.Publisher, msg: messages.Message) -> None:
        pub.put(messages.encode(msg))
        self.counters.send(str(pub.key_expr))

    def _publish_status(self) -> None:
        received, sent, rejected = self.counters.snapshot()
        median, p99, rate = self.counters.window()
        self._status_pub.put(messages.encode(messages.ServiceStatus(
            stamp_ns=time.time_ns(), service=self.service, node=self.node, host=self.host,
            pid=os.getpid(), state=self.state, uptime_s=time.monotonic() - self._started,
            received=received, sent=sent, rejected=rejected, latency_median_ms=median,
            latency_p99_ms=p99, queue_depth=self.queue_depth(), rate_hz=rate)))

    def _status_loop(self, stop: threading.Event) -> None:
        while not stop.wait(self.status_period_s):
            try:
                self._publish_status()
                with self._progress_lock:  # for a pacer that subscribed after the last input
                    self._publish_progress()
            except zenoh.ZError:  # the session is closing
                return


class _Serving:
    """Token declared and status thread running while inside (see :meth:`ServiceShell.inputs`)."""

    def __init__(self, shell: ServiceShell) -> None:
        self.shell = shell
        self._stop = threading.Event()
        self._thread = threading.Thread(target=shell._status_loop, args=(self._stop,),
                                        name="status", daemon=True)

    def __enter__(self) -> None:
        s = self.shell
        s.state = "running"
        realtime.freeze_heap()  # models and sessions are loaded: keep the collector off them
        self._token = transport.declare_health(s.session, s.namespace, s.node)
        s._publish_status()
        with s._progress_lock:
            s._publish_progress()  # the keys it consumes, all at 0
        self._thread.start()
        log.info("%s (%s) running on %s", s.node, s.service, s.host)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.shell.state = "stopping"
        self._token.undeclare()
