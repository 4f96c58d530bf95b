"""Two "PCs" on one machine for tests: Linux network namespaces joined by veth pairs, 2 ms apart.

:class:`TwoHosts` creates the namespaces ``gs-robot-<tag>`` and ``gs-vision-<tag>`` (loopback up
in each) so that the vision side reaches the robot side at ``tcp/10.23.0.1:7447`` (the address in
``launch/two-pcs.yaml``) over a link that delays every packet ``delay_ms`` each way:

- ``netem`` (where the kernel has ``sch_netem``): one veth pair, robot ``10.23.0.1/24`` and vision
  ``10.23.0.2/24``, ``tc qdisc add dev <veth> root netem delay 2ms`` on both ends;
- ``relay`` (no ``sch_netem``, e.g. a kernel built without it): a third namespace
  ``gs-link-<tag>`` between them, robot ``10.23.1.1/24`` -- link ``10.23.1.2/24`` and link
  ``10.23.0.1/24`` -- vision ``10.23.0.2/24``, and in it a TCP relay (``python -m tests.netns
  relay``, below) that accepts on ``10.23.0.1:7447`` and forwards to ``10.23.1.1:7447``, holding
  every chunk of bytes ``delay_ms`` in each direction. Zenoh between the routers is one TCP link
  (multicast scouting is off in every graspstate session), so for it the two are the same link;
  the relay prints how late it forwarded (its own overhead) when it stops.

Processes run in a namespace with ``ip netns exec NS ...`` (:meth:`TwoHosts.spawn`,
:meth:`TwoHosts.run`). Leaving the ``with`` (whatever happened) sends SIGINT to what
:meth:`TwoHosts.spawn` started, SIGKILL after a grace time, stops whatever else still runs in the
namespaces (SIGTERM, then SIGKILL) and deletes them (their veth pairs go with them).

By hand (as root, from the repository): ``.venv/bin/python -m tests.netns up --tag hand`` makes
``gs-robot-hand`` and ``gs-vision-hand`` and holds them until Ctrl-C; run anything in them with
``ip netns exec gs-robot-hand ...``.

:func:`unavailable_reason` says, in one line, why namespaces cannot be created here (not root,
no ``ip``, not permitted), or None.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROBOT_ADDR = "10.23.0.1"  # the robot PC as the vision PC reaches it (launch/two-pcs.yaml)
VISION_ADDR = "10.23.0.2"
ROUTER_PORT = 7447


def _ip() -> str | None:
    return shutil.which("ip") or next(
        (p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip") if os.access(p, os.X_OK)), None)


def _tc() -> str | None:
    return shutil.which("tc") or next(
        (p for p in ("/usr/sbin/tc", "/sbin/tc") if os.access(p, os.X_OK)), None)


def unavailable_reason() -> str | None:
    """Why network namespaces cannot be created here (one line), or None when they can: checks
    Linux, root, ``ip`` (iproute2), then creates a probe namespace with a veth pair in it and
    deletes it."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces need Linux (this is {sys.platform})"
    if os.geteuid() != 0:
        return "network namespaces need root (`ip netns add`); run the test as root"
    ip = _ip()
    if ip is None:
        return "`ip` (iproute2) is not installed: apt-get install iproute2"
    name = f"gs-probe-{os.getpid()}"
    out = subprocess.run([ip, "netns", "add", name], capture_output=True, text=True, timeout=20)
    if out.returncode != 0:
        return f"`ip netns add` is not permitted here: {(out.stderr or out.stdout).strip()}"
    try:
        veth = subprocess.run([ip, "-n", name, "link", "add", "probe0", "type", "veth", "peer",
                               "name", "probe1"], capture_output=True, text=True, timeout=20)
    finally:
        subprocess.run([ip, "netns", "del", name], capture_output=True, timeout=20)
    if veth.returncode != 0:
        return f"no veth pairs here (`ip link add ... type veth`): {veth.stderr.strip()}"
    return None


class NetnsError(RuntimeError):
    """A namespace command failed (the command and its output)."""


@dataclass
class Spawned:
    """A process :meth:`TwoHosts.spawn` started in a namespace, its output in ``log``."""

    name: str
    ns: str
    proc: subprocess.Popen[bytes]
    log: Path

    def running(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def stop(self, grace_s: float = 15.0) -> int:
        """SIGINT, SIGTERM after ``grace_s`` (SIGINT is ignored by a child of a background
        job), SIGKILL 3 s later; the exit code."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0)):
            if self.proc.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(wait_s)
        if self.proc.poll() is None:
            self.proc.kill()
        return self.proc.wait()


@dataclass
class TwoHosts:
    """The robot and vision namespaces (module docstring). A context manager."""

    tag: str
    log_dir: Path
    delay_ms: float = 2.0
    mode: str = "netem"  # how the delay is made, decided on entering: "netem" | "relay"
    note: str = ""  # why "relay" was used, when it was
    robot_ns: str = ""
    vision_ns: str = ""
    link_ns: str | None = None
    relay: Spawned | None = None
    spawned: list[Spawned] = field(default_factory=list)
    _created: list[str] = field(default_factory=list)
    _ipcmd: str = "ip"

    @property
    def robot_endpoint(self) -> str:
        """The robot PC's router as the vision namespace reaches it."""
        return f"tcp/{ROBOT_ADDR}:{ROUTER_PORT}"

    # --- lifetime ----------------------------------------------------------------------------
    def __enter__(self) -> TwoHosts:
        ip = _ip()
        if ip is None:
            raise NetnsError("`ip` (iproute2) is not installed")
        self._ipcmd = ip
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.robot_ns, self.vision_ns = f"gs-robot-{self.tag}", f"gs-vision-{self.tag}"
        try:
            for ns in (self.robot_ns, self.vision_ns):
                self._add_ns(ns)
            self._ip("-n", self.robot_ns, "link", "add", "to-vision", "type", "veth", "peer",
                     "name", "to-robot", "netns", self.vision_ns)
            netem = self._netem("to-vision", self.robot_ns)
            if netem is None:
                netem = self._netem("to-robot", self.vision_ns)
            if netem is None:
                self._address(self.robot_ns, "to-vision", f"{ROBOT_ADDR}/24")
                self._address(self.vision_ns, "to-robot", f"{VISION_ADDR}/24")
                self.mode = "netem"
            else:
                self.mode, self.note = "relay", netem
                self._ip("-n", self.robot_ns, "link", "del", "to-vision")
                self._relay_topology()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop what was spawned (SIGINT, then SIGKILL), kill what else runs in the namespaces,
        delete them. Idempotent; never raises."""
        for sp in reversed(self.spawned):
            with contextlib.suppress(Exception):
                sp.stop()
        self.spawned.clear()
        for ns in reversed(self._created):
            with contextlib.suppress(Exception):
                self._kill_rest(ns)
            with contextlib.suppress(Exception):
                subprocess.run([self._ipcmd, "netns", "del", ns], capture_output=True,
                               timeout=20)
        self._created.clear()

    # --- processes ---------------------------------------------------------------------------
    def argv(self, ns: str, argv: Sequence[str | os.PathLike[str]]) -> list[str]:
        """``ip netns exec NS ARGV...``."""
        return [self._ipcmd, "netns", "exec", ns, *map(str, argv)]

    def spawn(self, ns: str, argv: Sequence[str | os.PathLike[str]], name: str, *,
              cwd: Path | None = None, env: dict[str, str] | None = None) -> Spawned:
        """Start ``argv`` in namespace ``ns`` (``ip netns exec`` execs it: the pid is the
        command's), stdout and stderr to ``LOG_DIR/<name>.log``; stopped on leaving."""
        log = self.log_dir / f"{name}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen(self.argv(ns, argv), stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, cwd=cwd,
                                    env=dict(env or os.environ, PYTHONUNBUFFERED="1"))
        sp = Spawned(name, ns, proc, log)
        self.spawned.append(sp)
        return sp

    def run(self, ns: str, argv: Sequence[str | os.PathLike[str]], timeout_s: float, *,
            cwd: Path | None = None, env: dict[str, str] | None = None,
            ) -> subprocess.CompletedProcess[str]:
        """Run ``argv`` in ``ns`` to completion (stdout and stderr captured, text)."""
        return subprocess.run(self.argv(ns, argv), capture_output=True, text=True,
                              timeout=timeout_s, stdin=subprocess.DEVNULL, cwd=cwd,
                              env=dict(env or os.environ, PYTHONUNBUFFERED="1"))

    def relay_report(self) -> dict[str, object] | None:
        """After :meth:`close`: the relay's last line (how late it forwarded), if it ran."""
        if self.relay is None:
            return None
        for line in reversed(self.relay.output().splitlines()):
            with contextlib.suppress(ValueError):
                report = json.loads(line)
                if isinstance(report, dict):
                    return report
        return None

    # --- set-up ------------------------------------------------------------------------------
    def _ip(self, *args: str) -> str:
        out = subprocess.run([self._ipcmd, *args], capture_output=True, text=True, timeout=20)
        if out.returncode != 0:
            raise NetnsError(f"`ip {' '.join(args)}`: {(out.stderr or out.stdout).strip()}")
        return out.stdout

    def _add_ns(self, ns: str) -> None:
        self._ip("netns", "add", ns)
        self._created.append(ns)
        self._ip("-n", ns, "link", "set", "lo", "up")

    def _address(self, ns: str, dev: str, cidr: str) -> None:
        self._ip("-n", ns, "addr", "add", cidr, "dev", dev)
        self._ip("-n", ns, "link", "set", dev, "up")

    def _netem(self, dev: str, ns: str) -> str | None:
        """Add the netem delay on ``dev`` in ``ns``; None, or why it cannot be."""
        tc = _tc()
        if tc is None:
            return "`tc` (iproute2) is not installed"
        out = subprocess.run(self.argv(ns, [tc, "qdisc", "add", "dev", dev, "root", "netem",
                                            "delay", f"{self.delay_ms:g}ms"]),
                             capture_output=True, text=True, timeout=20)
        if out.returncode == 0:
            return None
        err = (out.stderr or out.stdout).strip()
        if "unknown" in err.lower():
            return f"the kernel has no sch_netem (`tc qdisc add ... netem`: {err})"
        return f"`tc qdisc add dev {dev} root netem delay {self.delay_ms:g}ms`: {err}"

    def _relay_topology(self) -> None:
        self.link_ns = f"gs-link-{self.tag}"
        self._add_ns(self.link_ns)
        self._ip("-n", self.robot_ns, "link", "add", "to-link", "type", "veth", "peer",
                 "name", "to-robot", "netns", self.link_ns)
        self._ip("-n", self.vision_ns, "link", "add", "to-link", "type", "veth", "peer",
                 "name", "to-vision", "netns", self.link_ns)
        self._address(self.robot_ns, "to-link", "10.23.1.1/24")
        self._address(self.link_ns, "to-robot", "10.23.1.2/24")
        self._address(self.link_ns, "to-vision", f"{ROBOT_ADDR}/24")
        self._address(self.vision_ns, "to-link", f"{VISION_ADDR}/24")
        self.relay = self.spawn(self.link_ns, [
            sys.executable, "-m", "tests.netns", "relay", "--listen",
            f"{ROBOT_ADDR}:{ROUTER_PORT}", "--to", f"10.23.1.1:{ROUTER_PORT}", "--delay-ms",
            f"{self.delay_ms:g}"], "relay", cwd=Path(__file__).resolve().parents[1])
        deadline = time.monotonic() + 20.0
        while "listening" not in self.relay.output():
            if not self.relay.running() or time.monotonic() > deadline:
                raise NetnsError(f"the delay relay did not start:\n{self.relay.output()}")
            time.sleep(0.05)

    def _pids(self, ns: str) -> list[int]:
        out = subprocess.run([self._ipcmd, "netns", "pids", ns], capture_output=True, text=True,
                             timeout=20)
        return [int(p) for p in out.stdout.split() if p.isdigit()]

    def _kill_rest(self, ns: str, grace_s: float = 3.0) -> None:
        """SIGTERM the processes still in ``ns`` (only ours can be there: the namespace is this
        object's), SIGKILL those left after ``grace_s``."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            pids = self._pids(ns)
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
            deadline = time.monotonic() + grace_s
            while pids and self._pids(ns) and time.monotonic() < deadline:
                time.sleep(0.05)


# ------------------------------------------------------------------------------- delay relay
class _Direction:
    """Bytes read from ``src`` are written to ``dst`` ``delay_s`` after they were read."""

    def __init__(self, src: socket.socket, dst: socket.socket, delay_s: float,
                 late: collections.deque[float]) -> None:
        self.src, self.dst, self.delay_s, self.late = src, dst, delay_s, late
        self.queue: collections.deque[tuple[float, bytes]] = collections.deque()
        self.cv = threading.Condition()

    def start(self) -> None:
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._write, daemon=True).start()

    def _read(self) -> None:
        data = b""
        try:
            while data := self.src.recv(1 << 16):
                with self.cv:
                    self.queue.append((time.monotonic() + self.delay_s, data))
                    self.cv.notify()
        except OSError:
            pass
        finally:
            with self.cv:
                self.queue.append((time.monotonic() + self.delay_s, b""))  # end of stream
                self.cv.notify()

    def _write(self) -> None:
        try:
            while True:
                with self.cv:
                    while not self.queue:
                        self.cv.wait()
                    due, data = self.queue[0]
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                    continue
                with self.cv:
                    self.queue.popleft()
                if not data:
                    break
                self.late.append(time.monotonic() - due)  # before: a full receiver blocks
                self.dst.sendall(data)
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                self.dst.shutdown(socket.SHUT_WR)
            with contextlib.suppress(OSError):
                self.src.shutdown(socket.SHUT_RD)


def relay_main(argv: Sequence[str] | None = None) -> int:
    """``python -m tests.netns relay --listen HOST:PORT --to HOST:PORT --delay-ms D``: a TCP
    relay that delays both directions; prints ``listening ...`` once bound and, on SIGINT or
    SIGTERM, one JSON line: connections, chunks and how late they left (ms)."""
    parser = argparse.ArgumentParser(prog="python -m tests.netns relay")
    parser.add_argument("--listen", required=True, metavar="HOST:PORT")
    parser.add_argument("--to", required=True, metavar="HOST:PORT")
    parser.add_argument("--delay-ms", type=float, default=2.0)
    parser.add_argument("--no-realtime", dest="realtime", action="store_false",
                        help="stay SCHED_OTHER (default: SCHED_FIFO where permitted)")
    args = parser.parse_args(argv)
    if args.realtime:
        # netem delays in the kernel, whatever the CPUs are busy with; a relay that waits for a
        # CPU behind the pipeline's processes would add that wait to the link. Its threads
        # (created below) inherit the policy; they block or sleep, never spin.
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    lhost, lport = args.listen.rsplit(":", 1)
    thost, tport = args.to.rsplit(":", 1)
    late: collections.deque[float] = collections.deque(maxlen=200_000)
    conns = 0
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even if inherited ignored
    server = socket.create_server((lhost, int(lport)), reuse_port=False)
    policy = "SCHED_FIFO" if os.sched_getscheduler(0) == os.SCHED_FIFO else "SCHED_OTHER"
    print(f"listening on {args.listen}, to {args.to}, {args.delay_ms:g} ms each way ({policy})",
          flush=True)
    try:
        while True:
            down, _ = server.accept()
            try:
                up = socket.create_connection((thost, int(tport)), timeout=5.0)
            except OSError as exc:
                print(f"upstream {args.to}: {exc}", flush=True)
                down.close()
                continue
            up.settimeout(None)
            for s in (down, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conns += 1
            _Direction(down, up, args.delay_ms * 1e-3, late).start()
            _Direction(up, down, args.delay_ms * 1e-3, late).start()
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        a = np.asarray(late, dtype=float) * 1e3
        report: dict[str, object] = {"connections": conns, "chunks": len(a)}
        if len(a):
            report.update(late_median_ms=round(float(np.median(a)), 3),
                          late_p99_ms=round(float(np.percentile(a, 99)), 3),
                          late_max_ms=round(float(a.max()), 3))
        print(json.dumps(report), flush=True)
    return 0


def up_main(argv: Sequence[str] | None = None) -> int:
    """``python -m tests.netns up [--tag T] [--delay-ms D]``: the two namespaces, by hand, until
    Ctrl-C (then whatever still runs in them is stopped and they are deleted)."""
    parser = argparse.ArgumentParser(prog="python -m tests.netns up")
    parser.add_argument("--tag", default="hand", help="names gs-robot-TAG, gs-vision-TAG")
    parser.add_argument("--delay-ms", type=float, default=2.0, help="each way")
    parser.add_argument("--log-dir", type=Path, default=None)
    args = parser.parse_args(argv)
    reason = unavailable_reason()
    if reason is not None:
        print(f"tests.netns: {reason}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    signal.signal(signal.SIGINT, signal.default_int_handler)
    log_dir = args.log_dir or Path(f"/tmp/gs-netns-{args.tag}")
    with TwoHosts(args.tag, log_dir, delay_ms=args.delay_ms) as net:
        how = f"relay ({net.note}; its log {log_dir}/relay.log)" if net.mode == "relay" \
            else "tc netem"
        print(f"namespaces {net.robot_ns} (robot) and {net.vision_ns} (vision): the vision side "
              f"reaches the robot side at {net.robot_endpoint}, {args.delay_ms:g} ms each way by "
              f"{how}. Ctrl-C deletes them.", flush=True)
        try:
            while True:
                time.sleep(3600)
        except (KeyboardInterrupt, SystemExit):
            pass
    report = net.relay_report()
    if report is not None:
        print(f"relay: {json.dumps(report)}")
    return 0


if __name__ == "__main__":
    commands = {"relay": relay_main, "up": up_main}
    if len(sys.argv) > 1 and sys.argv[1] in commands:
        sys.exit(commands[sys.argv[1]](sys.argv[2:]))
    sys.exit(f"usage: {sys.argv[0]} up [--tag T] [--delay-ms D] | relay --listen HOST:PORT "
             "--to HOST:PORT [--delay-ms D]")
