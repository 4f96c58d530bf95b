"""The one Zenoh helper every graspstate service uses: flags, config, session, keys, shutdown.

Every service takes the same transport flags (after zenoh-python's ``examples/common``)::

    --mode {peer,client,router}   session mode (default: the --zenoh-config file's, else peer)
    --connect ENDPOINT            endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)
    --listen ENDPOINT             endpoint to listen on (repeatable)
    --zenoh-config FILE           a Zenoh JSON5 config file, applied first
    --cfg KEY:VALUE               any config path with a JSON5 value, applied last (repeatable)
    --namespace NS                first key chunk(s) of every key (default graspstate)

Multicast scouting is off (``scouting/multicast/enabled=false``) unless ``--cfg`` turns it back
on: processes find each other through explicit endpoints only, so two runs on one machine do not
cross-talk. Sessions are closed explicitly (:func:`service_session`); Zenoh's callback threads
would otherwise keep a process alive after its main loop ends.

Keys are ``NS/suffix`` (``graspstate/hand/joint_state``); each running service holds the
liveliness token ``NS/health/<service>``. Payloads are msgpack (:mod:`graspstate.common.messages`
encodes and decodes them; nothing here does) published with the encoding :data:`ENCODING`.

A service's shell, in outline (subscribers and queryables first, then the token)::

    flag = ShutdownFlag().install()
    with service_session(args) as session:
        sub = session.declare_subscriber(key(args.namespace, "hand/joint_state"), on_joints)
        with declare_health(session, args.namespace, "fusion"):
            wait_for_shutdown(flag)

This is the only module of ``graspstate.common`` that imports Zenoh; the estimator cores do not.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from types import FrameType

import zenoh

from graspstate.common.log import get_logger

DEFAULT_NAMESPACE = "graspstate"
ENCODING = "application/msgpack"  # every graspstate payload; the player republishes it unchanged
_WILDCARD_CHARS = ("*", "$", "?", "#")  # wildcards and selector characters

log = get_logger("transport")


class InvalidKeyError(ValueError):
    """A key or key pattern is not valid; the text says which chunk and why."""


# --------------------------------------------------------------------------------------- flags
def add_transport_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the shared transport flags (see the module docstring) to ``parser``."""
    group = parser.add_argument_group("transport (Zenoh)")
    group.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                       help="Zenoh session mode (default: the --zenoh-config file's, else peer)")
    group.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--zenoh-config", metavar="FILE", default=None,
                       help="Zenoh JSON5 config file, applied before the other flags")
    group.add_argument("--cfg", metavar="KEY:VALUE", action="append", default=[],
                       help="config path and JSON5 value, applied last, e.g. "
                            "'transport/unicast/max_links:2' (repeatable)")
    group.add_argument("--namespace", metavar="NS", default=DEFAULT_NAMESPACE,
                       help="key namespace (default: %(default)s)")


def transport_args(
    *, connect: Iterable[str] = (), listen: Iterable[str] = (), mode: str = "peer",
    namespace: str = DEFAULT_NAMESPACE, zenoh_config: str | None = None,
    cfg: Iterable[str] = (),
) -> argparse.Namespace:
    """The namespace :func:`add_transport_arguments` would parse, for in-process callers."""
    return argparse.Namespace(mode=mode, connect=list(connect), listen=list(listen),
                              zenoh_config=zenoh_config, cfg=list(cfg),
                              namespace=namespace)


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """A :class:`zenoh.Config` from the transport flags in ``args``.

    Order: ``--zenoh-config`` file, then mode (``--mode``, else the file's, else peer), endpoints,
    multicast scouting off, then each ``--cfg``. Raises ValueError naming the flag when a value
    is rejected (a bad ``--zenoh-config`` file raises ``zenoh.ZError``).
    """
    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    mode = args.mode or (None if args.zenoh_config else "peer")  # the file's mode stands
    if mode is not None:
        _insert(conf, "mode", json.dumps(mode), "--mode")
    if args.connect:
        _insert(conf, "connect/endpoints", json.dumps(list(args.connect)), "--connect")
    if args.listen:
        _insert(conf, "listen/endpoints", json.dumps(list(args.listen)), "--listen")
    _insert(conf, "scouting/multicast/enabled", "false", "multicast scouting")
    for item in args.cfg:
        path, sep, value = item.partition(":")
        if not sep or not path or not value:
            raise ValueError(f"--cfg expects KEY:VALUE, got `{item}`")
        _insert(conf, path, value, f"--cfg {item}")
    return conf


def _insert(conf: zenoh.Config, path: str, value: str, flag: str) -> None:
    try:
        conf.insert_json5(path, value)
    except zenoh.ZError as exc:
        raise ValueError(f"{flag}: Zenoh rejects `{path}` = {value}: {exc}") from None


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """Open a Zenoh session configured by the transport flags; the caller closes it.

    Connecting to an endpoint nobody listens on yet is not an error: Zenoh keeps retrying.
    """
    session = zenoh.open(zenoh_config(args))
    log.debug("session %s open (connect %s, listen %s)", session.zid(), args.connect, args.listen)
    return session


def session_error(args: argparse.Namespace, exc: zenoh.ZError) -> str:
    """One line saying why ``open_session(args)`` failed, with the endpoints it was given."""
    detail = " ".join(str(exc).split())
    return (f"cannot open the Zenoh session (listen {','.join(args.listen) or '-'}, connect "
            f"{','.join(args.connect) or '-'}): {detail}")


@contextmanager
def service_session(args: argparse.Namespace) -> Iterator[zenoh.Session]:
    """Open a session from the flags, yield it, close it however the body ends (this also
    undeclares everything declared on it, health token included)."""
    session = open_session(args)
    try:
        yield session
    finally:
        session.close()


def declare_health(session: zenoh.Session, namespace: str, service: str) -> zenoh.LivelinessToken:
    """Declare the liveliness token ``NS/health/<service>``; hold the returned token (it is
    undeclared when dropped), e.g. ``with declare_health(...):`` around the service loop.

    Declare it once the service's subscribers and queryables exist: declarations travel in order,
    so a peer that sees the token is routed to them. (A publisher's ``matching_status`` can turn
    true a moment before the first sample is delivered to a newly declared subscriber; waiting
    for the token has no such gap.)
    """
    return session.liveliness().declare_token(health_key(namespace, service))


def wait_for_tokens(session: zenoh.Session, keys: Iterable[str], timeout_s: float,
                    stop: ShutdownFlag | None = None) -> list[str]:
    """Wait until a liveliness token exists on each of ``keys`` (concrete keys); return the keys
    still missing after ``timeout_s`` or once ``stop`` is set (empty list: all present)."""
    wanted = sorted(set(keys))
    missing = set(wanted)
    lock = threading.Lock()
    all_seen = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        with lock:
            missing.discard(str(sample.key_expr))
            if not missing:
                all_seen.set()

    if not wanted:
        return []
    subs = [session.liveliness().declare_subscriber(k, on_token, history=True) for k in wanted]
    deadline = time.monotonic() + timeout_s
    try:
        while not all_seen.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                break
    finally:
        for sub in subs:
            sub.undeclare()
    with lock:
        return sorted(missing)


def declare_publisher(
    session: zenoh.Session, full_key: str, *, block: bool = False
) -> zenoh.Publisher:
    """A publisher on ``full_key`` (e.g. from :func:`key`) with the graspstate encoding.

    ``block=True`` uses ``CongestionControl.BLOCK`` (wait for the queue instead of dropping), for
    data whose loss is not acceptable (recordings, replays).
    """
    check_key(full_key)
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    return session.declare_publisher(full_key, encoding=ENCODING, congestion_control=cc)


def publisher_matched(pub: zenoh.Publisher) -> bool:
    """Whether ``pub`` has a matching subscriber (zenoh-python returns a ``MatchingStatus``,
    whose ``matching`` says it; the object itself is always truthy)."""
    status: object = pub.matching_status
    return bool(getattr(status, "matching", status))


def wait_matched(pubs: Iterable[zenoh.Publisher], timeout_s: float,
                 stop: ShutdownFlag | None = None) -> list[str]:
    """Wait until every publisher has a matching subscriber, at most ``timeout_s`` (or until
    ``stop`` is set); the keys still unmatched (empty: all matched)."""
    pubs = list(pubs)
    deadline = time.monotonic() + timeout_s
    while True:
        unmatched = [str(p.key_expr) for p in pubs if not publisher_matched(p)]
        if (not unmatched or time.monotonic() >= deadline
                or (stop is not None and stop.is_set())):
            return unmatched
        time.sleep(0.01)


def comma_list(text: str) -> list[str]:
    """``"a, b,,c"`` -> ``["a", "b", "c"]`` (flags such as ``--wait-for`` and ``--keys``)."""
    return [s.strip() for s in text.split(",") if s.strip()]


def add_wait_arguments(parser: argparse.ArgumentParser, before: str,
                       timeout_help: str = "how long to wait for --wait-for services") -> None:
    """``--wait-for SERVICES`` (their ``NS/health/<service>`` tokens must exist ``before`` ...)
    and ``--wait-timeout S``."""
    parser.add_argument("--wait-for", default="", metavar="SERVICES",
                        help="comma-separated services whose NS/health/<service> token must exist "
                             f"before {before}, e.g. recorder,fusion")
    parser.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                        help=f"{timeout_help} (default: %(default)s s)")


def wait_for_services(session: zenoh.Session, health_keys: Iterable[str], timeout_s: float,
                      stop: ShutdownFlag | None = None) -> bool:
    """:func:`wait_for_tokens` on services' health keys (:func:`health_key`); False (the missing
    ones logged as an error) when some did not appear in ``timeout_s``."""
    missing = wait_for_tokens(session, health_keys, timeout_s, stop)
    if missing and not (stop is not None and stop.is_set()):
        log.error("no liveliness token after %.1f s on: %s", timeout_s, ", ".join(missing))
        return False
    return True


# ---------------------------------------------------------------------------------------- keys
def key(namespace: str, suffix: str) -> str:
    """The full publishing key ``namespace/suffix``; both parts are checked (no wildcards)."""
    full = f"{namespace}/{suffix}"
    check_key(full)
    return full


def key_pattern(namespace: str, pattern: str) -> str:
    """A subscription key expression: ``pattern`` as given if it starts with ``namespace/`` or
    equals it, else ``namespace/pattern``. Wildcards (``*``, ``**``) are allowed here."""
    full = pattern if pattern == namespace or pattern.startswith(namespace + "/") else (
        f"{namespace}/{pattern}")
    _check_chunks(full, allow_wildcards=True)
    return full


def health_key(namespace: str, service: str) -> str:
    """The liveliness key of a service: ``NS/health/<service>``."""
    return key(namespace, f"health/{service}")


def check_key(full: str) -> None:
    """Raise :class:`InvalidKeyError` unless ``full`` is a concrete key (no empty chunk, no
    wildcard or selector character)."""
    _check_chunks(full, allow_wildcards=False)


def _check_chunks(full: str, *, allow_wildcards: bool) -> None:
    if not full:
        raise InvalidKeyError("key is empty")
    for i, chunk in enumerate(full.split("/")):
        if not chunk:
            raise InvalidKeyError(
                f"key `{full}`: chunk {i} is empty (no leading, trailing or double slash)")
        if not allow_wildcards and any(c in chunk for c in _WILDCARD_CHARS):
            raise InvalidKeyError(
                f"key `{full}`: chunk {i} `{chunk}` has a wildcard or selector character; "
                "a publishing key must be concrete")
    try:
        zenoh.KeyExpr(full)  # the remaining rules (e.g. `**/**`, `a*b*`) are Zenoh's
    except zenoh.ZError as exc:
        raise InvalidKeyError(f"key `{full}`: {exc}") from None


# ------------------------------------------------------------------------------------ shutdown
class ShutdownFlag:
    """Set by SIGINT/SIGTERM (after :meth:`install`) or by :meth:`set`; services loop until set.

    Waiting on the flag (not ``time.sleep``) lets a service stop within one wait.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal: int | None = None  # the signal that set the flag, if one did

    def install(self) -> ShutdownFlag:
        """Route SIGINT and SIGTERM to this flag (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.signal = signum
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the flag is set or ``timeout_s`` passes; True if set."""
        return self._event.wait(timeout_s)


def wait_for_shutdown(flag: ShutdownFlag | None = None, poll_s: float = 0.2) -> ShutdownFlag:
    """Block until SIGINT/SIGTERM (or ``flag.set()``); returns the flag.

    Waits in short slices so the Python signal handler runs promptly in the main thread.
    """
    flag = flag or ShutdownFlag().install()
    while not flag.wait(poll_s):
        pass
    if flag.signal is not None:
        log.info("received %s, shutting down", signal.Signals(flag.signal).name)
    return flag
