"""``graspstate service recorder OUT.mcap``: write every sample under the namespace to MCAP.

Reads: ``NS/**`` (or the ``--keys`` patterns): every key, e.g. ``NS/hand/joint_state``
(JointState), ``NS/camera/image`` (Image), ``NS/camera/info`` (CameraInfo),
``NS/fusion/estimate`` (GraspEstimate); any other key too if its payload is a msgpack map with
``stamp_ns``. With ``--with-ground-truth`` also the simulator's truth, ``truth/NS/**``
(GroundTruth, RunTruth), which lives outside the namespace. Query replies are not samples and
are not seen.
Writes: the MCAP file only: payload bytes unchanged; MCAP ``publish_time`` = the message's
``stamp_ns`` (sensor time), MCAP ``log_time`` = its receive time, ns since the epoch on this
host's wall clock (``time.time_ns()`` in the Zenoh callback), so the file keeps the session's
real latencies (``log_time - publish_time``, plus the offset between the sensor's clock and this
host's) and ``graspstate service player --timing receive`` replays the arrivals as they were.
Channels of known keys carry their JSON Schema. Chunks are flushed as they fill, so a killed
recorder leaves a file readable up to its last full chunk; SIGINT/SIGTERM close it cleanly
(summary written).
Queryable: ``NS/recorder/stats`` replies the counts so far as JSON (``{"written": {key: n},
"invalid": {key: n}, "dropped": n}``, encoding ``application/json``).
Liveliness: ``NS/health/recorder``, declared after the subscribers: a peer that sees the token
is already being recorded.

Invalid payloads are counted and skipped (logged once per key), never a crash; the counts are
logged at exit. Exit code 0, or 1 if writing failed (e.g. disk full), 2 on bad arguments or if
the session cannot open (e.g. the listen port is in use: OUT is then left untouched).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import zenoh

from graspstate.common import transport
from graspstate.common.log import get_logger
from graspstate.common.messages import TRUTH_ROOT
from graspstate.common.recording import RecordingWriter
from graspstate.services.recorder.core import SampleRecorder

log = get_logger("recorder")
STATS_SUFFIX = "recorder/stats"  # queryable below the namespace


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("output", help="MCAP file to write (replaced if it exists)")
    parser.add_argument("--keys", default="**", metavar="PATTERN",
                        help="comma-separated key expressions to record, below the namespace "
                             "unless they start with it (default: %(default)s, i.e. NS/**)")
    parser.add_argument("--with-ground-truth", action="store_true",
                        help="also record the simulator's truth keys (truth/NS/**)")
    parser.add_argument("--chunk-size", type=int, default=1 << 20, metavar="BYTES",
                        help="MCAP chunk size; a chunk is flushed to disk when full "
                             "(default: %(default)s)")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                        help="chunk compression (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    try:
        patterns = [transport.key_pattern(args.namespace, p.strip())
                    for p in args.keys.split(",") if p.strip()]
        if not patterns:
            raise ValueError("--keys: no key expression given")
        if args.with_ground_truth:
            patterns.append(f"{TRUTH_ROOT}/{args.namespace}/**")
        if args.chunk_size <= 0:
            raise ValueError(f"--chunk-size is {args.chunk_size}, expected > 0")
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    # The session first: the writer replaces OUT, which must survive e.g. a listen port in use.
    try:
        session = transport.open_session(args)
    except zenoh.ZError as exc:
        log.error("%s", transport.session_error(args, exc))
        return 2
    with contextlib.closing(session):  # closing also undeclares everything declared on it
        try:
            writer = RecordingWriter(args.output, chunk_size=args.chunk_size,
                                     compression=args.compression, flush_every_chunk=True)
        except (OSError, ValueError) as exc:
            log.error("%s", exc)
            return 2
        return _record(args, session, patterns, writer)


def _record(args: argparse.Namespace, session: zenoh.Session, patterns: list[str],
            writer: RecordingWriter) -> int:
    """Subscribe, hold the health token until SIGINT/SIGTERM (or a failed disk), close the file."""
    flag = transport.ShutdownFlag().install()
    recorder = SampleRecorder(writer, on_error=flag.set)  # a failed disk stops the service

    def on_sample(sample: zenoh.Sample) -> None:
        # Runs on a Zenoh thread: take the receive time, copy the bytes and return; the writer
        # thread does the rest.
        if sample.kind == zenoh.SampleKind.PUT:
            receive_ns = time.time_ns()
            recorder.submit(str(sample.key_expr), sample.payload.to_bytes(), receive_ns)

    def on_stats_query(query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(recorder.stats().as_dict()),
                    encoding=zenoh.Encoding.APPLICATION_JSON)

    try:
        subs = [session.declare_subscriber(p, on_sample) for p in patterns]
        stats_key = transport.key(args.namespace, STATS_SUFFIX)
        stats = session.declare_queryable(stats_key, on_stats_query)
        with transport.declare_health(session, args.namespace, "recorder"):
            log.info("recording %s to %s", ", ".join(patterns), args.output)
            transport.wait_for_shutdown(flag)
        for sub in subs:  # no sample after this, so the queue's end is final
            sub.undeclare()
        stats.undeclare()
    finally:
        log.info("closed %s: %s", args.output, recorder.close().summary())
    return 1 if recorder.error is not None else 0
