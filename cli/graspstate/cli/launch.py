"""``graspstate launch FILE.yaml [--host NAME] [--check]``: run one host's part of the pipeline.

The launch file (``launch/README.md``; parsed and checked by
:mod:`graspstate.common.launch_graph`) names the nodes, the hosts they run on and the keys they
read and write. On ``--host NAME`` (default: the file's only host) this command

1. checks the whole file and each of this host's nodes against its service's own parser, before
   anything starts (one line naming file, node and field; exit 2);
2. opens a Zenoh session in **router** mode on the host's ``listen`` endpoints, connected to its
   ``connect`` endpoints (the other hosts' routers); the host's nodes and any external client
   (a player, a recorder, the user's controller) connect to it (:attr:`Launcher.endpoint`);
3. spawns each enabled node of the host, ``graspstate service SERVICE --namespace NS --connect
   ROUTER [--node ID --host-name HOST] [--config F] [--input-x KEY]... [--output-y KEY]...
   [params]``, its stdout and stderr to ``LOG_DIR/<node>.log`` (default
   ``out/launch/<file stem>-<host>/``), and shows "waiting for N nodes: ..." until their
   liveliness tokens ``NS/health/<node>`` appear;
4. supervises them: a node that exits unexpectedly is restarted after 0.5 s, doubling to 10 s
   for repeated crashes (back to 0.5 s once it ran 30 s), its restarts counted; a node that exits
   with code 2 (bad configuration) before it came up is not restarted: its last log line is
   shown, everything stops, exit 1;
5. shows one status line per node (host, state, pid, input rate, latency median/p99, restarts)
   from the ``ServiceStatus`` each node publishes on ``NS/status/<node>``: redrawn in place once
   a second on a terminal, else plain lines every 5 s;
6. on Ctrl-C or SIGTERM sends SIGTERM to every node (they close their sessions), SIGKILL to those
   still running after 5 s, and exits 0.

``--check`` only checks and prints the plan: the nodes of each host and their command lines.

:class:`Launcher` is the same machinery for Python callers (``graspstate demo``)::

    graph = load_graph("launch/demo.yaml").with_host("local", listen=["tcp/127.0.0.1:7500"])
    with Launcher(graph, "local", Path("out/launch/demo-local")) as launcher:
        missing = launcher.wait_ready(60.0)     # [] once every node's token is there
        ... connect clients to launcher.endpoint ...
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TextIO

import zenoh

from graspstate.common import messages, transport
from graspstate.common.launch_graph import (
    LaunchError,
    LaunchGraph,
    NodePlan,
    load_graph,
    plan_nodes,
)
from graspstate.common.log import get_logger
from graspstate.common.progress import Progress

log = get_logger("launch")

BACKOFF_FIRST_S = 0.5  # first restart delay; doubled per crash ...
BACKOFF_MAX_S = 10.0  # ... up to this
BACKOFF_RESET_S = 30.0  # a node up this long starts again at BACKOFF_FIRST_S
STOP_TIMEOUT_S = 5.0  # SIGTERM, then SIGKILL after this
EXIT_BAD_CONFIG = 2  # a service's exit code for bad configuration
FINAL_STATES = ("exited", "failed", "stopped")


class LaunchStartError(RuntimeError):
    """The launcher cannot start (e.g. its router's port is in use); one line."""


@dataclass(frozen=True)
class NodeInfo:
    """One node as the launcher sees it (:meth:`Launcher.status`).

    ``state``: ``starting`` (spawned, no health token yet), ``running`` (token present;
    ``stopping`` if its status says so), ``backoff`` (crashed, restart pending), ``exited``
    (ended and not restarted, by its restart policy), ``failed`` (bad configuration),
    ``stopped`` (by the launcher).
    """

    id: str
    service: str
    host: str
    state: str
    pid: int | None
    restarts: int
    healthy: bool
    exit_code: int | None  # of the last run that ended
    status: messages.ServiceStatus | None  # the latest on NS/status/<id>, of the current run
    log: Path


def entry_point() -> list[str]:
    """The command that runs ``graspstate``: the venv's entry point beside the interpreter, else
    ``python -m graspstate.cli``."""
    script = Path(sys.executable).with_name("graspstate")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "graspstate.cli"]


_GUARD: list[str] | None = None


def _orphan_guard() -> list[str]:
    """``setpriv --pdeathsig KILL --`` where available (Linux, util-linux): a node then gets
    SIGKILL if the launcher dies without stopping it (e.g. SIGKILL); else nothing. KILL, not
    TERM: a node whose router vanished can be stuck inside Zenoh with the GIL held, where a
    TERM handler never runs (seen with the recorder); a recording keeps its flushed chunks."""
    global _GUARD
    if _GUARD is None:
        _GUARD = []
        setpriv = shutil.which("setpriv") if sys.platform.startswith("linux") else None
        if setpriv is not None:
            with contextlib.suppress(OSError, subprocess.SubprocessError):
                out = subprocess.run([setpriv, "--help"], capture_output=True, text=True,
                                     timeout=5)
                if "--pdeathsig" in out.stdout:
                    _GUARD = [setpriv, "--pdeathsig", "KILL", "--"]
    return _GUARD


def plan_host(graph: LaunchGraph, host: str) -> list[NodePlan]:
    """Check ``host``'s enabled nodes against their services' parsers and give their command
    lines (:func:`graspstate.common.launch_graph.plan_nodes` with the services of this build);
    raises LaunchError."""
    from graspstate.cli.service import SERVICES, build_service_parser

    graph.check_host(host)
    return plan_nodes(graph, SERVICES, build_service_parser, host=host)


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def last_log_line(path: Path) -> str:
    """The last non-empty line of a node's log (its error line, usually), or ""."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 8192))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [ln for ln in lines if ln and not ln.startswith("--- graspstate launch")]
    return lines[-1] if lines else ""


class _Node:
    """Supervision state of one node (guarded by the launcher's lock)."""

    def __init__(self, plan: NodePlan, log_path: Path) -> None:
        self.plan = plan
        self.log = log_path
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.restarts = 0
        self.backoff_s = BACKOFF_FIRST_S
        self.started_at = 0.0
        self.next_start: float | None = None
        self.state = "starting"
        self.came_up = False  # its token appeared during the current run
        self.exit_code: int | None = None

    @property
    def id(self) -> str:
        return self.plan.node.id


class Launcher:
    """Runs one host's nodes of a launch graph: a Zenoh router, the node processes, their
    restarts, health and status (module docstring). A context manager (start, stop).

    ``graph``: a checked graph (:func:`graspstate.common.launch_graph.load_graph`); ``host``:
    which host's nodes (default: the only host); ``log_dir``: one ``<node>.log`` each (default
    ``out/launch/<stem>-<host>``); ``plans``: the nodes' command lines (default:
    :func:`plan_host`, which checks them); ``on_event``: called with one line per event (start,
    crash, restart, failure; default: logged); ``entry``: the ``graspstate`` command.
    Raises LaunchError (from :func:`plan_host`) when a node does not fit its service.
    """

    def __init__(self, graph: LaunchGraph, host: str | None = None,
                 log_dir: Path | str | None = None, *, plans: Sequence[NodePlan] | None = None,
                 on_event: Callable[[str], None] | None = None,
                 entry: Sequence[str] | None = None, env: Mapping[str, str] | None = None,
                 stop_timeout_s: float = STOP_TIMEOUT_S) -> None:
        self.graph = graph
        self.host = host if host is not None else graph.default_host()
        self.host_spec = graph.check_host(self.host)
        self.log_dir = Path(log_dir) if log_dir is not None else (
            Path("out/launch") / f"{graph.stem}-{self.host}")
        plans = list(plans) if plans is not None else plan_host(graph, self.host)
        self._nodes = {p.node.id: _Node(p, self.log_dir / f"{p.node.id}.log") for p in plans}
        self._by_health = {n.plan.health_name: n for n in self._nodes.values()}
        self._on_event = on_event or (lambda line: log.info("%s", line))
        self._entry = list(entry) if entry is not None else entry_point()
        self._env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.stop_timeout_s = stop_timeout_s
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._healthy: set[str] = set()  # health names whose token is present
        self._status: dict[str, messages.ServiceStatus] = {}
        self._session: zenoh.Session | None = None
        self._declared: list[object] = []
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._failed = threading.Event()
        self.failure: str | None = None  # the line saying why everything stopped, if it did

    # --- properties --------------------------------------------------------------------------
    @property
    def endpoint(self) -> str:
        """What this host's nodes and local clients connect to (the router's first listen
        endpoint, 0.0.0.0 as 127.0.0.1)."""
        return self.host_spec.local_endpoint

    @property
    def session(self) -> zenoh.Session:
        """The router's session (e.g. to subscribe to the estimates without a second one)."""
        if self._session is None:
            raise RuntimeError("the launcher is not started")
        return self._session

    @property
    def node_ids(self) -> list[str]:
        return list(self._nodes)

    @property
    def namespace(self) -> str:
        return self.graph.namespace

    # --- lifetime ----------------------------------------------------------------------------
    def __enter__(self) -> Launcher:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def start(self) -> None:
        """Open the router, watch health and status, spawn every node (returns at once; see
        :meth:`wait_ready`). LaunchStartError if the router cannot open."""
        if self._session is not None:
            raise RuntimeError("launcher already started")
        args = transport.transport_args(listen=self.host_spec.listen,
                                        connect=self.host_spec.connect, mode="router",
                                        namespace=self.namespace)
        try:
            self._session = transport.open_session(args)
        except zenoh.ZError as exc:
            raise LaunchStartError(transport.session_error(args, exc)) from None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        ns = self.namespace
        self._declared.append(self._session.liveliness().declare_subscriber(
            transport.key_pattern(ns, "health/*"), self._on_health, history=True))
        self._declared.append(self._session.declare_subscriber(
            transport.key_pattern(ns, "status/*"), self._on_status))
        now = time.monotonic()
        with self._lock:
            for node in self._nodes.values():
                node.next_start = now
        # Every spawn happens on the supervisor thread: a node's parent-death signal
        # (_orphan_guard) is tied to the thread that started it.
        self._thread = threading.Thread(target=self._supervise, name="launch-supervisor",
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float | None = None) -> None:
        """SIGTERM every node, SIGKILL those still running after ``timeout_s`` (default 5 s),
        close the router. Idempotent."""
        if timeout_s is not None:
            self.stop_timeout_s = timeout_s
        self._stopping.set()
        with self._lock:
            self._changed.notify_all()
        if self._thread is not None:
            self._thread.join(self.stop_timeout_s + 10.0)
            self._thread = None
        self._terminate_all()  # in case the thread never ran (or start failed half-way)
        if self._session is not None:
            for item in self._declared:
                with contextlib.suppress(zenoh.ZError):
                    item.undeclare()  # type: ignore[attr-defined]
            self._declared.clear()
            self._session.close()
            self._session = None

    # --- queries -----------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float,
                   on_progress: Callable[[list[str]], None] | None = None) -> list[str]:
        """Wait until every node's health token is present; the nodes still missing after
        ``timeout_s``, or as soon as a node failed (see :attr:`failure`) or the launcher stops
        (empty list: all up). ``on_progress(missing)`` is called whenever that list changes."""
        deadline = time.monotonic() + timeout_s
        last: list[str] | None = None
        with self._lock:
            while True:
                missing = [n.id for n in self._nodes.values()
                           if n.plan.health_name not in self._healthy]
                if on_progress is not None and missing != last:
                    self._lock.release()
                    try:
                        on_progress(missing)
                    finally:
                        self._lock.acquire()
                    last = missing
                left = deadline - time.monotonic()
                if not missing or left <= 0 or self._failed.is_set() or self._stopping.is_set():
                    return missing
                self._changed.wait(min(left, 0.2))

    def status(self) -> dict[str, NodeInfo]:
        """Node id -> :class:`NodeInfo`, in file order."""
        with self._lock:
            return {n.id: self._info(n) for n in self._nodes.values()}

    def _info(self, n: _Node) -> NodeInfo:
        healthy = n.plan.health_name in self._healthy
        running = n.proc is not None and n.proc.poll() is None
        status = self._status.get(n.plan.health_name) if running else None
        if running:
            state = "running" if healthy else "starting"
            if status is not None and status.state == "stopping":
                state = "stopping"
        else:
            state = n.state
        return NodeInfo(id=n.id, service=n.plan.node.service, host=n.plan.node.host,
                        state=state, pid=n.proc.pid if n.proc is not None else None,
                        restarts=n.restarts, healthy=healthy and running,
                        exit_code=n.exit_code, status=status, log=n.log)

    def finished(self) -> bool:
        """True once no node runs or will run again (each exited, failed or stopped)."""
        with self._lock:
            return all(n.proc is None and n.next_start is None and n.state in FINAL_STATES
                       for n in self._nodes.values())

    # --- Zenoh callbacks ---------------------------------------------------------------------
    def _on_health(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._healthy.add(name)
                node = self._by_health.get(name)
                if node is not None and node.proc is not None and not node.came_up:
                    node.came_up = True
                    self._event(f"{node.id}: up ({time.monotonic() - node.started_at:.1f} s, "
                                f"pid {node.proc.pid})")
            else:
                self._healthy.discard(name)
            self._changed.notify_all()

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            msg = messages.decode(messages.ServiceStatus, sample.payload.to_bytes())
        except messages.MessageError:
            return
        with self._lock:
            self._status[msg.node] = msg

    # --- supervision -------------------------------------------------------------------------
    def _event(self, line: str) -> None:
        try:
            self._on_event(line)
        except Exception:  # a display error must not stop the supervisor
            log.exception("launch event callback failed")

    def _supervise(self) -> None:
        try:
            while not self._stopping.is_set():
                with self._lock:
                    now = time.monotonic()
                    for node in self._nodes.values():
                        if self._failed.is_set():
                            break
                        if node.proc is not None and node.proc.poll() is not None:
                            self._exited(node, int(node.proc.returncode), now)
                        if node.next_start is not None and now >= node.next_start:
                            self._spawn(node, now)
                    self._changed.wait(0.05)
        finally:
            self._terminate_all()

    def _spawn(self, node: _Node, now: float) -> None:
        node.next_start = None
        argv = [*_orphan_guard(), *self._entry, *node.plan.argv]
        node.starts += 1
        if node.starts > 1:
            node.restarts += 1
        stamp = datetime.datetime.now().isoformat(timespec="seconds")
        try:
            with open(node.log, "ab") as out:
                out.write(f"--- graspstate launch: start {node.starts} at {stamp}: "
                          f"{shlex.join(node.plan.argv)}\n".encode())
                out.flush()
                node.proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL, env=self._env,
                                             start_new_session=True)
        except OSError as exc:
            node.proc = None
            node.state = "failed"
            self._fail(f"{node.id}: cannot start `{shlex.join(argv)}`: {exc}")
            return
        node.started_at = now
        node.came_up = False
        node.state = "starting"
        self._status.pop(node.plan.health_name, None)
        self._event(f"{node.id}: started (pid {node.proc.pid})" if node.starts == 1 else
                    f"{node.id}: restarted (pid {node.proc.pid}, restart {node.restarts})")

    def _exited(self, node: _Node, code: int, now: float) -> None:
        node.proc = None
        node.exit_code = code
        self._status.pop(node.plan.health_name, None)
        how = describe_exit(code)
        if code == EXIT_BAD_CONFIG and not node.came_up:
            node.state = "failed"
            line = last_log_line(node.log)
            self._fail(f"{node.id} ({node.plan.node.service}): {how} (bad configuration) "
                       f"before it came up: {line or 'no output'} (log: {node.log})")
            return
        policy = node.plan.node.restart
        if policy == "never" or (policy == "on-failure" and code == 0):
            node.state = "exited"
            self._event(f"{node.id}: {how}; not restarted (restart: {policy})")
            return
        if now - node.started_at >= BACKOFF_RESET_S:
            node.backoff_s = BACKOFF_FIRST_S
        delay = node.backoff_s
        node.backoff_s = min(BACKOFF_MAX_S, node.backoff_s * 2)
        node.next_start = now + delay
        node.state = "backoff"
        self._event(f"{node.id}: {how} after {now - node.started_at:.1f} s; restart "
                    f"{node.restarts + 1} in {delay:g} s (log: {node.log})")

    def _fail(self, line: str) -> None:
        self.failure = line
        self._failed.set()
        for other in self._nodes.values():
            other.next_start = None
        self._event(line)
        self._changed.notify_all()

    def _terminate_all(self) -> None:
        """SIGTERM the running nodes, wait, SIGKILL the rest (called without the lock held)."""
        with self._lock:
            procs = [(n, n.proc) for n in self._nodes.values() if n.proc is not None]
            for n in self._nodes.values():
                n.next_start = None
        for _n, proc in procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout_s
        for n, proc in procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._event(f"{n.id}: still running {self.stop_timeout_s:.0f} s after SIGTERM, "
                            "SIGKILL")
                proc.kill()
                proc.wait()
        with self._lock:
            for n, proc in procs:
                if n.proc is proc:
                    n.exit_code = proc.returncode
                    n.proc = None
                    if n.state not in ("failed", "exited"):
                        n.state = "stopped"


# ------------------------------------------------------------------------------------ display
COLUMNS = ("node", "host", "state", "pid", "rate_Hz", "lat_med_ms", "lat_p99_ms", "restarts")


def status_rows(infos: Mapping[str, NodeInfo]) -> list[tuple[str, ...]]:
    """One row of :data:`COLUMNS` per node (``-`` where a node publishes no status)."""
    rows: list[tuple[str, ...]] = []
    for info in infos.values():
        s = info.status
        rows.append((info.id, info.host, info.state, str(info.pid) if info.pid else "-",
                     f"{s.rate_hz:.1f}" if s else "-", f"{s.latency_median_ms:.2f}" if s else "-",
                     f"{s.latency_p99_ms:.2f}" if s else "-", str(info.restarts)))
    return rows


def format_status(infos: Mapping[str, NodeInfo]) -> list[str]:
    """The status table: a header and one aligned line per node."""
    rows = [COLUMNS, *status_rows(infos)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    return ["  ".join(c.ljust(w) if i < 3 else c.rjust(w)
                      for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip()
            for r in rows]


def plain_status(info: NodeInfo) -> str:
    """One self-describing line of a node, for logs: ``status fusion: host local, running,
    pid 123, 200.0 Hz, latency 0.21/0.48 ms (median/p99), restarts 0``."""
    s = info.status
    rate = f"{s.rate_hz:.1f} Hz, latency {s.latency_median_ms:.2f}/{s.latency_p99_ms:.2f} ms " \
        "(median/p99), " if s else ""
    return (f"status {info.id}: host {info.host}, {info.state}, pid {info.pid or '-'}, {rate}"
            f"restarts {info.restarts}")


class StatusBoard:
    """The live status lines: redrawn in place on a terminal (every ``period_s``, default 1 s),
    else printed as plain lines (every 5 s); events are printed above the table as they come."""

    def __init__(self, stream: TextIO | None = None, interactive: bool | None = None,
                 period_s: float | None = None) -> None:
        self.stream: IO[str] = stream if stream is not None else sys.stdout
        isatty = getattr(self.stream, "isatty", None)
        self.interactive = bool(isatty and isatty()) if interactive is None else interactive
        self.period_s = period_s if period_s is not None else (1.0 if self.interactive else 5.0)
        self._drawn = 0
        self._next = 0.0
        self._events: list[str] = []
        self._lock = threading.Lock()

    def event(self, line: str) -> None:
        """An event line (any thread): at once when plain, at the next redraw on a terminal."""
        stamp = datetime.datetime.now().strftime("%H:%M:%S")
        with self._lock:
            if self.interactive:
                self._events.append(f"{stamp} {line}")
                return
            self.stream.write(f"{stamp} {line}\n")
            self.stream.flush()

    def tick(self, infos: Mapping[str, NodeInfo], force: bool = False) -> None:
        """Draw the table if its period passed (or ``force``)."""
        now = time.monotonic()
        if not force and now < self._next:
            return
        self._next = now + self.period_s
        lines = format_status(infos)
        with self._lock:
            out = []
            if self.interactive:
                if self._drawn:
                    out.append(f"\x1b[{self._drawn}F\x1b[J")  # up to the table's top, clear
                out += [f"{e}\n" for e in self._events]
                self._events.clear()
                out += [f"{ln}\n" for ln in lines]
                self._drawn = len(lines)
            else:
                out += [f"{plain_status(info)}\n" for info in infos.values()]
            self.stream.write("".join(out))
            self.stream.flush()


# --------------------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE.yaml", help="launch file (launch/)")
    parser.add_argument("--host", default=None, metavar="NAME",
                        help="the host whose nodes to run (default: the file's only host)")
    parser.add_argument("--check", action="store_true",
                        help="only check the file and print the plan (nodes, hosts, commands)")
    parser.add_argument("--enable", action="append", default=[], metavar="ID",
                        help="run node ID even if the file disables it (repeatable)")
    parser.add_argument("--disable", action="append", default=[], metavar="ID",
                        help="do not run node ID (repeatable)")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="the router's endpoint(s) instead of the host's listen (repeatable)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="other routers instead of the host's connect (repeatable), e.g. "
                             "the robot PC's address")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="key namespace instead of the file's")
    parser.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                        help="one <node>.log per node (default: out/launch/<stem>-<host>/)")
    parser.add_argument("--ready-timeout", type=float, default=60.0, metavar="S",
                        help="how long start-up may take before the missing nodes are named "
                             "(default: %(default)s s; supervision goes on)")


def _load(args: argparse.Namespace) -> tuple[LaunchGraph, list[str], dict[str, list[NodePlan]]]:
    """The graph, the hosts to plan and their plans (LaunchError on any problem)."""
    graph = load_graph(args.file, enable=args.enable, disable=args.disable)
    if args.namespace is not None:
        graph = graph.with_namespace(args.namespace)
    hosts = [args.host] if args.host is not None else (
        list(graph.hosts) if args.check else [graph.default_host()])
    for host in hosts:
        graph.check_host(host)
    if args.listen is not None or args.connect is not None:
        if len(hosts) != 1:
            raise LaunchError(f"{graph.source}: --listen/--connect: name the host with --host")
        graph = graph.with_host(hosts[0], listen=args.listen, connect=args.connect)
    from graspstate.cli.service import SERVICES, build_service_parser

    # A service this PC cannot import is an error only for the host being run (or checked
    # with --host); `--check` of the whole file notes it ("not checked here").
    strict = args.host is not None or not args.check
    plans = {h: plan_nodes(graph, SERVICES, build_service_parser, host=h,
                           strict_hosts=[h] if strict else [])
             for h in hosts}
    return graph, hosts, plans


def format_plan(graph: LaunchGraph, plans: Mapping[str, Sequence[NodePlan]]) -> list[str]:
    """The ``--check`` text: per host its router and the command line of each node."""
    lines = [f"{graph.source}: namespace {graph.namespace}, {len(graph.hosts)} host(s), "
             f"{sum(n.enabled for n in graph.nodes)} of {len(graph.nodes)} nodes enabled; OK"]
    entry = "graspstate"
    for host, host_plans in plans.items():
        spec = graph.hosts[host]
        lines.append(f"host {host}: router listen {', '.join(spec.listen)}; connect "
                     f"{', '.join(spec.connect) or '-'}; nodes connect to {spec.local_endpoint}")
        for plan in host_plans:
            note = f"  ({plan.note})" if plan.note else ""
            lines.append(f"  {plan.node.id}: {entry} {shlex.join(plan.argv)}{note}")
        for node in graph.nodes_on(host, enabled_only=False):
            if not node.enabled:
                lines.append(f"  {node.id}: disabled (graspstate launch ... --enable {node.id})")
    return lines


def run(args: argparse.Namespace) -> int:
    try:
        graph, hosts, plans = _load(args)
    except LaunchError as exc:
        print(f"graspstate launch: {exc}", file=sys.stderr)
        return 2
    if args.check:
        print("\n".join(format_plan(graph, plans)))
        return 0
    host = hosts[0]
    flag = transport.ShutdownFlag().install()
    board = StatusBoard()
    launcher = Launcher(graph, host, args.log_dir, plans=plans[host], on_event=board.event)
    names = launcher.node_ids
    print(f"graspstate launch {args.file}: host {host}, router on "
          f"{', '.join(launcher.host_spec.listen)} (clients connect to {launcher.endpoint}), "
          f"{len(names)} node(s), logs in {launcher.log_dir}/", flush=True)
    try:
        launcher.start()
    except LaunchStartError as exc:
        print(f"graspstate launch: {exc}", file=sys.stderr)
        return 2
    try:
        _startup(launcher, names, args.ready_timeout, flag)
        while not flag.wait(0.2):
            if launcher.failure is not None or launcher.finished():
                break
            board.tick(launcher.status())
        board.tick(launcher.status(), force=True)
    finally:
        launcher.stop()
    if launcher.failure is not None:
        print(f"graspstate launch: {launcher.failure}", file=sys.stderr)
        return 1
    ended = launcher.status()
    print(f"graspstate launch: stopped {len(ended)} node(s)", flush=True)
    if flag.is_set():
        return 0
    return 0 if all(i.exit_code == 0 for i in ended.values()) else 1


def _startup(launcher: Launcher, names: list[str], timeout_s: float,
             flag: transport.ShutdownFlag) -> None:
    """"waiting for N nodes: a, b" with a bar (terminal) or lines, until all are up."""
    print(f"waiting for {len(names)} node(s): {', '.join(names)}", file=sys.stderr, flush=True)
    with Progress("start-up", total=len(names)) as bar:
        done = 0

        def on_progress(missing: list[str]) -> None:
            nonlocal done
            up = len(names) - len(missing)
            if up > done:
                detail = (f"waiting for {len(missing)}: {', '.join(missing)}" if missing
                          else "all up")
                bar.advance(up - done, detail=detail)
                done = up

        deadline = time.monotonic() + timeout_s
        missing = names
        while not flag.is_set() and launcher.failure is None:
            missing = launcher.wait_ready(min(0.5, max(0.0, deadline - time.monotonic())),
                                          on_progress)
            if not missing or time.monotonic() >= deadline:
                break
    if missing and launcher.failure is None and not flag.is_set():
        logs = ", ".join(str(launcher.status()[m].log) for m in missing)
        print(f"graspstate launch: not up after {timeout_s:g} s: {', '.join(missing)} "
              f"(logs: {logs}); still supervising", file=sys.stderr, flush=True)
