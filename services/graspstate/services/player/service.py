"""``graspstate service player R.mcap``: publish a recording back onto Zenoh with its timing.

Reads: an MCAP recording (every channel, or those chosen by ``--keys``; a recorded session's
service reports, ``NS/status/<node>`` and ``NS/progress/<node>``, only when ``--keys`` names
them); with ``--pace``, the paced nodes' :class:`~graspstate.common.messages.Progress` on
``NS/progress/<node>``.
Writes: each recorded key, with the recorded payload bytes unchanged (no decode, no re-encode),
encoding ``application/msgpack``, ``CongestionControl.BLOCK`` (a replay loses nothing). Keys ending
in a known message key (``hand/joint_state``: JointState, ``camera/image``: Image,
``camera/info``: CameraInfo, ... see ``messages.KEYS``) are published under ``--namespace``;
other keys as recorded. Simulator truth (``truth/NS/ground_truth``, ``truth/NS/run``) is played
only with ``--with-ground-truth``, on ``truth/<--namespace>/...``: outside the namespace, so no
``NS/**`` subscriber of the estimator receives it.
Liveliness: ``NS/health/player`` while it runs.

Timing (``--timing``): ``sensor`` (default) plays the messages in stamp order, message i
``(stamp_i - stamp_0) / speed`` seconds after the pass starts; ``receive`` plays them in the order
and at the times the recorder received them (MCAP ``log_time``, see
:mod:`graspstate.common.recording`), so a recorded live session's late arrivals (a feature set
150 ms after its image's stamp) come late again. For files made from stamps (``graspstate sim``)
both are the same. ``--speed 0``: as fast as the subscribers take them.

Pacing (``--pace NODE[,NODE...]``, for evaluation: as fast as the pipeline goes, nothing
dropped; ``--speed`` is then ignored): a message of recorded time ``s`` is published only once
every paced node has handled every message already published, on each key it reported in its
``Progress.handled`` (a full key, or a key expression it subscribed to), whose recorded time is
``<= s - --pace-window`` (see :class:`~graspstate.services.player.core.ProgressPacer`); at the
end of a pass the player waits until they have handled everything. A node that has sent no
Progress yet is asked for one (a query on ``NS/progress/<node>``; a node may answer it or simply
publish) and waited for up to ``--wait-timeout`` s; a node whose progress stops for
``--pace-timeout`` s while the player waits on it ends the replay: one error line naming the
node and what it has not handled, exit 1.

At the end the player logs the messages published per key and the wall time. Exits 0 when the
recording is done (never with ``--loop``; SIGINT/SIGTERM stop it, also while it waits), 1 when
``--wait-for`` services do not appear or a paced node does not keep up, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter
from collections.abc import Callable

import zenoh

from graspstate.common import messages, transport
from graspstate.common.log import get_logger
from graspstate.common.recording import TIMINGS, RecordingReader, check_timing
from graspstate.services.player.core import (
    PaceError,
    ProgressPacer,
    check_speed,
    replay_key,
    schedule,
    select_keys,
)

log = get_logger("player")
PROGRESS_QUERY_PERIOD_S = 0.5  # how often a node that has not reported is asked again


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="MCAP file to play")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="replay speed, x recorded time; 0 = as fast as possible "
                             "(default: %(default)s; ignored with --pace)")
    parser.add_argument("--timing", choices=TIMINGS, default="sensor",
                        help="schedule by the sensor stamps, or by the recorded receive times "
                             "(MCAP log_time: the late arrivals of a live session again) "
                             "(default: %(default)s)")
    parser.add_argument("--keys", default="",
                        help="comma-separated keys to play (full, or below the namespace, or a "
                             "key's end such as hand/joint_state); default: all but the "
                             "recorded services' status/progress")
    parser.add_argument("--with-ground-truth", action="store_true",
                        help="also publish the simulator's truth keys (truth/NS/...), for a "
                             "live evaluation or a visualiser; off by default")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until stopped")
    transport.add_wait_arguments(parser, "playing", "how long to wait for --wait-for services "
                                                    "and for the first Progress of --pace nodes")
    parser.add_argument("--wait-matched", type=float, default=2.0, metavar="S",
                        help="wait up to S seconds until every key has a subscriber "
                             "(default: %(default)s; 0: do not wait)")
    parser.add_argument("--pace", default="", metavar="NODE[,NODE...]",
                        help="pace by these nodes' progress (NS/progress/<node>): as fast as "
                             "they handle the messages, none dropped; --speed is ignored")
    parser.add_argument("--pace-window", type=float, default=0.25, metavar="S",
                        help="how far, in seconds of recorded time, the replay may run ahead of "
                             "the paced nodes (default: %(default)s)")
    parser.add_argument("--pace-timeout", type=float, default=30.0, metavar="S",
                        help="error (exit 1) when a paced node makes no progress for S seconds "
                             "while the player waits on it (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    try:
        check_speed(args.speed)
        timing = check_timing(args.timing)
        nodes = transport.comma_list(args.pace)
        pacer = ProgressPacer(nodes, args.pace_window) if nodes else None
        if not (math.isfinite(args.pace_timeout) and args.pace_timeout > 0):
            raise ValueError(f"--pace-timeout is {args.pace_timeout}, expected a number > 0")
        progress_keys = {n: transport.key(args.namespace, f"progress/{n}") for n in nodes}
        reader = RecordingReader(args.recording)
        recorded = [c.key for c in reader.channels(timing)]
        keys = select_keys(recorded, transport.comma_list(args.keys), args.namespace,
                           with_ground_truth=args.with_ground_truth)
        targets = {k: replay_key(k, args.namespace) for k in keys}
        for target in targets.values():
            transport.check_key(target)
        tokens = [transport.health_key(args.namespace, s)
                  for s in transport.comma_list(args.wait_for)]
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    if timing == "receive" and not reader.has_receive_times():
        log.info("%s has no receive times (log_time = stamp): --timing receive plays it by its "
                 "stamps", args.recording)
    if pacer is not None and args.speed != 1.0:
        log.info("--pace: --speed %g is ignored (as fast as the paced nodes go)", args.speed)
    flag = transport.ShutdownFlag().install()
    with transport.service_session(args) as session:
        # Subscribers and publishers first, then the token (see graspstate.common.transport).
        subs = [] if pacer is None else [
            session.declare_subscriber(k, _progress_handler(pacer, n))
            for n, k in progress_keys.items()]
        pubs = {k: transport.declare_publisher(session, t, block=True) for k, t in targets.items()}
        with transport.declare_health(session, args.namespace, "player"):
            found = transport.wait_for_services(session, tokens, args.wait_timeout, stop=flag)
            if flag.is_set():
                return 0
            if not found:
                return 1
            unmatched = transport.wait_matched(pubs.values(), args.wait_matched, flag)
            if unmatched and not flag.is_set():
                log.warning("no subscriber after %.1f s on: %s (playing anyway)",
                            args.wait_matched, ", ".join(unmatched))
            if pacer is not None:
                silent = _await_progress(session, pacer, progress_keys, args.wait_timeout, flag)
                if silent:
                    log.error("--pace: no Progress after %.1f s from: %s", args.wait_timeout,
                              ", ".join(f"{n} (on {progress_keys[n]})" for n in silent))
                    return 1
            sent: Counter[str] = Counter()
            passes = 0
            start = time.monotonic()
            try:
                while not flag.is_set():
                    if passes and pacer is not None:
                        pacer.new_pass()
                    _play_pass(reader, keys, pubs, targets, args.speed, timing, flag, sent,
                               pacer, args)
                    passes += 1
                    if not args.loop:
                        break
            except PaceError as exc:
                log.error("--pace: %s (on %s); stopped after %d messages", exc,
                          progress_keys[exc.node], sum(sent.values()))
                return 1
            finally:
                for sub in subs:
                    sub.undeclare()
                wall_s = time.monotonic() - start
                log.info("published %d messages on %d keys in %d pass(es) in %.3f s%s: %s",
                         sum(sent.values()), len(keys), passes, wall_s,
                         " (stopped)" if flag.is_set() else "",
                         ", ".join(f"{k}: {n}" for k, n in sorted(sent.items())) or "none")
    return 0


def _progress_handler(pacer: ProgressPacer, node: str) -> Callable[[zenoh.Sample], None]:
    """A callback that hands ``node``'s Progress samples to ``pacer`` (runs on Zenoh threads; a
    payload that does not decode is logged once and skipped)."""
    warned = False

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal warned
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            progress = messages.decode(messages.Progress, sample.payload.to_bytes())
        except messages.MessageError as exc:
            if not warned:
                warned = True
                log.warning("%s: not a Progress, skipped: %s", sample.key_expr, exc)
            return
        pacer.on_progress(progress, node)

    return on_sample


def _await_progress(session: zenoh.Session, pacer: ProgressPacer, keys: dict[str, str],
                    timeout_s: float, flag: transport.ShutdownFlag) -> list[str]:
    """Wait until every paced node has reported once, asking the silent ones (a query on their
    progress key) every :data:`PROGRESS_QUERY_PERIOD_S`; the nodes still silent after
    ``timeout_s`` (empty: all reported, or ``flag`` was set)."""
    handlers = {n: _progress_handler(pacer, n) for n in keys}
    deadline = time.monotonic() + timeout_s
    asked = -math.inf
    while (silent := pacer.unreported()) and not flag.is_set():
        now = time.monotonic()
        if now >= deadline:
            return silent
        if now - asked >= PROGRESS_QUERY_PERIOD_S:
            asked = now
            for n in silent:
                session.get(keys[n], _on_reply(handlers[n]), timeout=PROGRESS_QUERY_PERIOD_S)
        pacer.wait_for_progress(min(PROGRESS_QUERY_PERIOD_S, deadline - now))
    return []


def _on_reply(handler: Callable[[zenoh.Sample], None]) -> Callable[[zenoh.Reply], None]:
    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            handler(reply.ok)

    return on_reply


def _play_pass(reader: RecordingReader, keys: list[str], pubs: dict[str, zenoh.Publisher],
               targets: dict[str, str], speed: float, timing: str,
               flag: transport.ShutdownFlag, sent: Counter[str], pacer: ProgressPacer | None,
               args: argparse.Namespace) -> None:
    """Publish one pass of the recording on schedule (or paced); stop early when ``flag`` is
    set. Counts what it publishes per published key in ``sent``; PaceError from the pacer."""
    start = time.monotonic()
    items = reader.messages(keys=keys, decode=False, timing=check_timing(timing))
    for item in schedule(items, 0.0 if pacer is not None else speed, check_timing(timing)):
        pub = pubs.get(item.key)  # the reader also yields keys ending in a chosen one: skip
        if pub is None:
            continue
        if pacer is not None:
            if not pacer.wait(item.time_ns, first_timeout_s=args.wait_timeout,
                              stall_timeout_s=args.pace_timeout, stop=flag.is_set):
                return
        else:
            delay = start + item.offset_s - time.monotonic()
            # Waiting on the flag, not sleeping, so SIGINT stops a slow replay at once. Late
            # items (delay <= 0) go out immediately: the player never skips one to catch up.
            if (delay > 0.0 and flag.wait(delay)) or flag.is_set():
                return
        if flag.is_set():
            return
        target = targets[item.key]
        if pacer is not None:
            pacer.published(target, item.time_ns)
        pub.put(item.data)
        sent[target] += 1
    if pacer is not None:  # the end of the pass: until the paced nodes have handled everything
        pacer.wait(None, first_timeout_s=args.wait_timeout, stall_timeout_s=args.pace_timeout,
                   stop=flag.is_set)
