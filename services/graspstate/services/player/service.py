"""``graspstate service player R.mcap``: publish a recording back onto Zenoh with its timing.

Reads: an MCAP recording (every channel, or those chosen by ``--keys``).
Writes: each recorded key, with the recorded payload bytes unchanged (no decode, no re-encode),
encoding ``application/msgpack``, ``CongestionControl.BLOCK`` (a replay loses nothing). Keys ending
in a known message key (``hand/joint_state``: JointState, ``camera/image``: Image,
``camera/info``: CameraInfo, ... see ``messages.KEYS``) are published under ``--namespace``;
other keys as recorded. Simulator truth (``truth/NS/ground_truth``, ``truth/NS/run``) is played
only with ``--with-ground-truth``, on ``truth/<--namespace>/...``: outside the namespace, so no
``NS/**`` subscriber of the estimator receives it.
Liveliness: ``NS/health/player`` while it runs.

Message i of a pass is published ``(stamp_i - stamp_0) / speed`` seconds after the pass starts
(``--speed 0``: as fast as the subscribers take them). Exits 0 when the recording is done (never
with ``--loop``; SIGINT/SIGTERM stop it), 1 when ``--wait-for`` services do not appear, 2 on bad
arguments.
"""

from __future__ import annotations

import argparse
import time

import zenoh

from graspstate.common import transport
from graspstate.common.log import get_logger
from graspstate.common.recording import RecordingReader
from graspstate.services.player.core import check_speed, replay_key, schedule, select_keys

log = get_logger("player")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="MCAP file to play")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="replay speed, x recorded time; 0 = as fast as possible "
                             "(default: %(default)s)")
    parser.add_argument("--keys", default="",
                        help="comma-separated keys to play (full, or below the namespace, or a "
                             "key's end such as hand/joint_state); default: all")
    parser.add_argument("--with-ground-truth", action="store_true",
                        help="also publish the simulator's truth keys (truth/NS/...), for a "
                             "live evaluation or a visualiser; off by default")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until stopped")
    parser.add_argument("--wait-for", default="", metavar="SERVICES",
                        help="comma-separated services whose NS/health/<service> token must exist "
                             "before playing, e.g. recorder,fusion")
    parser.add_argument("--wait-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for --wait-for services (default: %(default)s s)")
    parser.add_argument("--wait-matched", type=float, default=2.0, metavar="S",
                        help="wait up to S seconds until every key has a subscriber "
                             "(default: %(default)s; 0: do not wait)")


def run(args: argparse.Namespace) -> int:
    try:
        check_speed(args.speed)
        reader = RecordingReader(args.recording)
        recorded = [c.key for c in reader.channels()]
        keys = select_keys(recorded, _split(args.keys), args.namespace,
                           with_ground_truth=args.with_ground_truth)
        targets = {k: replay_key(k, args.namespace) for k in keys}
        for target in targets.values():
            transport.check_key(target)
        tokens = [transport.health_key(args.namespace, s) for s in _split(args.wait_for)]
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    flag = transport.ShutdownFlag().install()
    with transport.service_session(args) as session:
        # Publishers first, then the token (see graspstate.common.transport).
        pubs = {k: transport.declare_publisher(session, t, block=True) for k, t in targets.items()}
        with transport.declare_health(session, args.namespace, "player"):
            missing = transport.wait_for_tokens(session, tokens, args.wait_timeout, stop=flag)
            if flag.is_set():
                return 0
            if missing:
                log.error("no liveliness token after %.1f s on: %s", args.wait_timeout,
                          ", ".join(missing))
                return 1
            _wait_matched(pubs, args.wait_matched, flag)
            passes = sent = 0
            while not flag.is_set():
                sent += _play_pass(reader, keys, pubs, args.speed, flag)
                passes += 1
                if not args.loop:
                    break
            log.info("published %d messages on %d keys in %d pass(es)%s", sent, len(keys), passes,
                     " (stopped)" if flag.is_set() else "")
    return 0


def _play_pass(reader: RecordingReader, keys: list[str], pubs: dict[str, zenoh.Publisher],
               speed: float, flag: transport.ShutdownFlag) -> int:
    """Publish one pass of the recording on schedule; stop early when ``flag`` is set."""
    sent = 0
    start = time.monotonic()
    for item in schedule(reader.messages(keys=keys, decode=False), speed):
        delay = start + item.offset_s - time.monotonic()
        # Waiting on the flag, not sleeping, so SIGINT stops a slow replay at once. Late items
        # (delay <= 0) go out immediately: the player never skips a message to catch up.
        if (delay > 0.0 and flag.wait(delay)) or flag.is_set():
            break
        pub = pubs.get(item.key)  # the reader also yields keys ending in a chosen one: skip
        if pub is not None:
            pub.put(item.data)
            sent += 1
    return sent


def _wait_matched(pubs: dict[str, zenoh.Publisher], timeout_s: float,
                  flag: transport.ShutdownFlag) -> None:
    """Wait until every publisher has a matching subscriber, for at most ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while timeout_s > 0 and not flag.is_set():
        unmatched = [str(p.key_expr) for p in pubs.values() if not p.matching_status]
        if not unmatched:
            return
        if time.monotonic() >= deadline:
            log.warning("no subscriber after %.1f s on: %s (playing anyway)", timeout_s,
                        ", ".join(unmatched))
            return
        flag.wait(0.01)


def _split(csv: str) -> list[str]:
    return [s.strip() for s in csv.split(",") if s.strip()]
