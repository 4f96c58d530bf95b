"""``graspstate service foxglove``: serve the pipeline to Foxglove over its WebSocket protocol.

Reads: every key under the namespace (``NS/**``: joint states, images, camera info, scene init,
contacts, torque contacts, features, estimates from ``NS/fusion/estimate`` and
``NS/eval/<mode>/estimate``); with ``--with-ground-truth`` also the simulator's truth
(``truth/NS/**``), outside the namespace. Keys of no graspstate type are ignored; payloads that
do not decode are counted and logged once per key, never a crash.
Serves: a Foxglove WebSocket server (foxglove-sdk; subprotocols ``foxglove.sdk.v1`` and
``foxglove.websocket.v1``) on ``--host``/``--port`` (default ``ws://127.0.0.1:8765``) with the
channels of :data:`graspstate.services.foxglove.core.TOPICS`, each with the SDK's protobuf
schema; log time = the message's ``stamp_ns`` (the robot clock). ``docs/foxglove/README.md``
lists the channels; open Foxglove on ``ws://HOST:PORT``.
Liveliness: ``NS/health/foxglove``, declared after the subscribers (start this service before
the player, or give the player ``--wait-for foxglove``, so the SceneInit with the models is seen;
until one is, the hand is the shipped one and the object has no mesh).

Thin shell: Zenoh callbacks copy the payload into a bounded queue; the main thread decodes, runs
the :class:`~graspstate.services.foxglove.core.Bridge` and logs on the channels (one thread owns
the Bridge). A full queue (a slow viewer machine) drops the newest samples and counts them.
SIGINT/SIGTERM stop it cleanly (server stopped, session closed). Exit status 0; 2 on bad
arguments, a port in use or a Zenoh session that cannot open (one error line).
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import signal
from collections import Counter

import foxglove
import zenoh
from foxglove.messages import FrameTransforms, SceneUpdate

from graspstate.common import transport
from graspstate.common.log import get_logger
from graspstate.common.messages import TRUTH_ROOT, MessageError, decode
from graspstate.services.foxglove.core import TOPIC_TF, Bridge, ChannelSet, message_type

log = get_logger("foxglove")
QUEUE_SIZE = 20_000  # samples (about 20 s of the whole pipeline at its rates)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="address the WebSocket server binds to (default: %(default)s; "
                             "0.0.0.0 for every interface)")
    parser.add_argument("--port", type=int, default=8765,
                        help="WebSocket port (default: %(default)s; 0: any free port, logged)")
    parser.add_argument("--with-ground-truth", action="store_true",
                        help="also subscribe to the simulator's truth (truth/NS/**): the "
                             "translucent true object, errors and NEES")
    parser.add_argument("--no-tags", action="store_true",
                        help="do not detect AprilTags for the image overlay")
    parser.add_argument("--scene-period", type=float, default=1.0, metavar="S",
                        help="resend the meshes every S seconds of stamp time, for viewers that "
                             "connect later (default: %(default)s)")


class Pump:
    """Decodes queued samples in order and logs their Foxglove messages (main thread only)."""

    def __init__(self, bridge: Bridge, channels: ChannelSet) -> None:
        self.bridge = bridge
        self.channels = channels
        self.queue: queue.Queue[tuple[str, bytes]] = queue.Queue(QUEUE_SIZE)
        self.received = 0
        self.dropped = 0
        self.invalid: Counter[str] = Counter()

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback thread: copy and enqueue, nothing else."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            self.queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            self.dropped += 1

    def handle(self, key: str, data: bytes) -> None:
        kind = message_type(key)
        if kind is None:
            return
        try:
            msg = decode(kind, data)
        except MessageError as exc:
            if not self.invalid[key]:
                log.warning("%s: %s (further errors on this key are counted)", key, exc)
            self.invalid[key] += 1
            return
        self.received += 1
        try:
            outputs = self.bridge.on_message(key, msg)
        except (ValueError, OSError) as exc:  # e.g. a SceneInit naming models not found here
            if not self.invalid[key]:
                log.warning("%s: cannot convert: %s", key, exc)
            self.invalid[key] += 1
            return
        self.channels.log(outputs, msg.stamp_ns)

    def run(self, flag: transport.ShutdownFlag, poll_s: float = 0.1) -> None:
        """Until ``flag`` is set: take the next sample (waiting up to ``poll_s``), handle it."""
        while not flag.is_set():
            try:
                key, data = self.queue.get(timeout=poll_s)
            except queue.Empty:
                continue
            self.handle(key, data)


def run(args: argparse.Namespace) -> int:
    try:
        if not 0 <= args.port <= 65535:
            raise ValueError(f"--port {args.port}: expected 0..65535")
        if args.scene_period <= 0:
            raise ValueError(f"--scene-period {args.scene_period}: expected S > 0")
        patterns = [transport.key_pattern(args.namespace, "**")]
        if args.with_ground_truth:
            patterns.append(f"{TRUTH_ROOT}/{args.namespace}/**")
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name="graspstate", host=args.host, port=args.port,
                                       context=context)
    except RuntimeError as exc:  # FoxgloveError, e.g. "Failed to bind port: Address in use"
        log.error("cannot serve Foxglove on %s:%d: %s", args.host, args.port,
                  str(exc).removeprefix("FoxgloveError: "))
        return 2
    try:
        try:
            session = transport.open_session(args)
        except zenoh.ZError as exc:
            log.error("%s", transport.session_error(args, exc))
            return 2
        with contextlib.closing(session):
            return _serve(args, session, patterns, context, server.port)
    finally:
        server.stop()


def _serve(args: argparse.Namespace, session: zenoh.Session, patterns: list[str],
           context: foxglove.Context, port: int) -> int:
    flag = transport.ShutdownFlag().install()
    detector = None
    if not args.no_tags:
        from graspstate.services.foxglove.camera import make_tag_detector

        detector = make_tag_detector()
    channels = ChannelSet(context)
    # The channels every run has, made before a viewer connects: it then gets them in its first
    # advertisement. (foxglove-sdk 0.30 may answer a subscription that follows a channel's
    # advertisement at once with "unknown channel"; Foxglove subscribes again on reconnect.)
    channels.declare(TOPIC_TF, FrameTransforms)
    channels.declare("/scene/hand", SceneUpdate)
    if args.with_ground_truth:
        channels.declare("/scene/object_truth", SceneUpdate)
    bridge = Bridge(args.namespace, with_truth=args.with_ground_truth, tag_detector=detector,
                    scene_period_s=args.scene_period)
    pump = Pump(bridge, channels)
    try:
        subs = [session.declare_subscriber(p, pump.on_sample) for p in patterns]
        with transport.declare_health(session, args.namespace, "foxglove"):
            log.info("serving Foxglove on ws://%s:%d (%s)", args.host, port, ", ".join(patterns))
            pump.run(flag)
            if flag.signal is not None:
                log.info("received %s, shutting down", signal.Signals(flag.signal).name)
        for sub in subs:
            sub.undeclare()
    finally:
        n_channels = len(channels.channels)
        channels.close()
        log.info("stopped: %d messages converted, %d invalid, %d dropped (queue full), "
                 "%d channels", pump.received, sum(pump.invalid.values()), pump.dropped,
                 n_channels)
    return 0
