"""Shared test helpers: free ports, Zenoh sessions on loopback, ``graspstate`` subprocesses, waits.

Import as ``from tests.helpers import ...``. Typical process test::

    port = free_port()
    args = ["service", "recorder", out, "--listen", endpoint(port)]
    with GraspstateProcess(args, tmp_path) as rec:
        with zenoh_session(connect=[endpoint(port)]) as session:
            wait_for_service(session, "recorder", rec)
            ...
        assert rec.stop() == 0, rec.logs()

Every wait has a generous timeout (the suite runs on two shared cores) and fails with the
process's log in the message; processes are killed on leaving the ``with`` whatever happened.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import zenoh

from graspstate.common import transport

GRASPSTATE = Path(sys.executable).with_name("graspstate")  # the venv's entry point
T = TypeVar("T")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to 0, read, release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    """The Zenoh endpoint ``tcp/127.0.0.1:PORT``."""
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def zenoh_session(*, connect: Sequence[str] = (), listen: Sequence[str] = (),
                  namespace: str = transport.DEFAULT_NAMESPACE) -> Iterator[zenoh.Session]:
    """A peer session configured exactly as a service with these flags; closed on exit."""
    args = transport.transport_args(connect=connect, listen=listen, namespace=namespace)
    session = transport.open_session(args)
    try:
        yield session
    finally:
        session.close()


class GraspstateProcess:
    """``graspstate ARGS...`` as a subprocess, stdout and stderr captured to files in ``log_dir``.

    A context manager: on exit the process gets SIGKILL if it is still running.
    """

    def __init__(self, args: Sequence[str], log_dir: Path, name: str | None = None) -> None:
        self.args = [str(a) for a in args]
        name = name or "_".join(self.args[:2]).replace("/", "_")
        self._out_path = Path(log_dir) / f"{name}.stdout"
        self._err_path = Path(log_dir) / f"{name}.stderr"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self._out_path, "wb") as out, open(self._err_path, "wb") as err:
            self.proc = subprocess.Popen([str(GRASPSTATE), *self.args], stdout=out, stderr=err,
                                         env=env)

    def __enter__(self) -> GraspstateProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.kill()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def send(self, sig: int) -> None:
        """Send ``sig`` (e.g. ``signal.SIGINT``) unless the process has already exited."""
        if self.running():
            self.proc.send_signal(sig)

    def wait(self, timeout_s: float) -> int:
        """The exit code; raises AssertionError (with the logs) if still running at timeout."""
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{self.args} still running after {timeout_s} s\n"
                                 f"{self.logs()}") from None

    def stop(self, timeout_s: float = 20.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` and wait for the exit code."""
        self.send(sig)
        return self.wait(timeout_s)

    def kill(self) -> None:
        """SIGKILL this process if it runs, and reap it."""
        if self.running():
            self.proc.kill()
        self.proc.wait()

    def stdout(self) -> str:
        """What the process wrote to stdout so far."""
        return self._out_path.read_text(errors="replace")

    def stderr(self) -> str:
        """What the process wrote to stderr so far (its log)."""
        return self._err_path.read_text(errors="replace")

    def logs(self) -> str:
        """Command, exit status, stdout and stderr, for assertion messages."""
        status = "running" if self.running() else f"exit {self.proc.returncode}"
        return (f"$ graspstate {' '.join(self.args)}  [{status}]\n--- stdout\n{self.stdout()}"
                f"--- stderr\n{self.stderr()}")


def wait_until(condition: Callable[[], T], timeout_s: float, what: str = "condition",
               *procs: GraspstateProcess, interval_s: float = 0.02) -> T:
    """Poll ``condition`` until it returns a truthy value and return it.

    Raises AssertionError after ``timeout_s``, or as soon as one of ``procs`` exits, with the
    logs of ``procs`` in the message.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        dead = [p for p in procs if not p.running()]
        if dead or time.monotonic() > deadline:
            reason = "a process exited" if dead else f"timed out after {timeout_s} s"
            logs = "\n".join(p.logs() for p in procs)
            raise AssertionError(f"waiting for {what}: {reason}\n{logs}")
        time.sleep(interval_s)


def wait_for_service(session: zenoh.Session, service: str, proc: GraspstateProcess | None = None,
                     timeout_s: float = 30.0, namespace: str = transport.DEFAULT_NAMESPACE) -> None:
    """Wait until ``NS/health/<service>`` is alive as seen from ``session``."""
    key = transport.health_key(namespace, service)
    procs = (proc,) if proc is not None else ()
    wait_until(lambda: not transport.wait_for_tokens(session, [key], 0.5), timeout_s,
               f"liveliness token {key}", *procs)
