"""``graspstate service sim SCENARIO|--scenario FILE.yaml``: a simulated run, live on Zenoh.

What a robot's hand driver and camera would publish, paced in real time: the same run as
``graspstate sim ... --out R.mcap`` with the same flags (:func:`graspstate.services.sim.runner.
add_run_arguments`), message for message, with the same stamps and payloads.

Reads: nothing from Zenoh. The scenario is scripted; the estimator never sees the simulator's
state, only these messages.

Writes (keys below ``--namespace`` are remappable, for launch files):

- ``NS/scene/init`` (SceneInit, ``--output-scene-init``): first, then again every
  ``--scene-init-period`` seconds of wall time (default 1 s), so that a service that joins late
  still gets its models and initial estimate. A re-sent SceneInit is the same payload (same
  stamp, same seq), which is harmless: the fusion service resets on a SceneInit with a new stamp
  only, and evaluation reads a recording's first SceneInit;
- ``NS/hand/joint_state`` (JointState, ``--output-joint-state``): at the joint rate;
- ``NS/camera/info`` (CameraInfo, ``--output-camera-info``) and ``NS/camera/image`` (Image,
  ``--output-image``): at the camera rate, stamped with the capture time;
- ``truth/NS/ground_truth`` (GroundTruth) and ``truth/NS/run`` (RunTruth, re-sent with the
  SceneInit): outside the namespace, so no ``NS/**`` subscription of the estimator sees them.

Every publisher uses ``CongestionControl.DROP``: a live driver waits for nobody.

Timing. The message stamped ``s`` is published at wall time ``t0 + (s - s0) / --speed``, where
``s0`` and ``t0`` are the first message's stamp and publish time (s). Stamps are the simulated
robot clock (``graspstate sim``'s: 1 ms physics steps from a fixed start), not the wall clock.
The simulation runs in its own thread, ``--lookahead`` simulated seconds (default 1 s) ahead of
the wall clock at most (it is scripted: nothing it computes depends on the pipeline), and the
first message goes out once it is that far ahead: a slow camera frame, or a stretch where the
simulation runs slower than real time, does not hold back the joint states. When it still falls
behind (a machine slower than ``--speed`` times real time for longer than the lookahead lasts),
messages go out late, never skipped.

Counters (the status on ``NS/status/<node>``): each message counts as received (the simulated
sensors are the service's inputs) when it is due, as sent on its key when published; the
latency figures are the lateness, publish time minus due time (ms); a message more than
``--late-ms`` late also counts as rejected ``late``, and a warning is logged at most once a
second while messages are late.

``--loop`` runs the scenario again at the end, until stopped. Each pass is the same run,
re-stamped to continue the robot clock: its stamps are shifted so that its first one is due when
the pass is ready (on the 1 ms step grid, after the last stamp sent), and every key's seq
continues; so each pass has a SceneInit with a new stamp (the fusion service resets on it) and
time never runs backwards.

Exits 0 at the end of the run (never with ``--loop``) and on SIGINT/SIGTERM (the session is
closed); 1 when the simulation fails or the ``--wait-for`` services do not appear; 2 on bad
configuration before the session opens: one log line naming the problem (a bad scenario file,
hand or object, rates, output keys), or argparse's usage and error lines for a bad flag or an
unknown scenario name.
"""

from __future__ import annotations

import argparse
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import msgspec
import zenoh

from graspstate.common import messages, transport
from graspstate.common.log import get_logger
from graspstate.services.shell import ServiceShell, ShellError, add_node_arguments

if TYPE_CHECKING:
    from graspstate.services.sim.core import Simulation

log = get_logger("sim")

# driver key suffix -> name of its output flag (--output-joint-state: args.output_joint_state)
OUTPUTS: dict[str, str] = {
    "scene/init": "scene_init",
    "hand/joint_state": "joint_state",
    "camera/info": "camera_info",
    "camera/image": "image",
}
# The run's once-only messages (by _key), re-sent for late joiners.
LATCHED = frozenset(("scene/init", "truth/run"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # MuJoCo and OpenCV (the sim extra): without them this raises ModuleNotFoundError naming
    # the package, as `graspstate config` and `graspstate service` expect.
    from graspstate.services.sim.runner import add_run_arguments, positive

    add_run_arguments(parser)
    parser.add_argument("--speed", type=positive, default=1.0,
                        help="x real time: the message stamped s goes out (s - s0) / speed after "
                             "the first (default: %(default)s)")
    parser.add_argument("--loop", action="store_true",
                        help="run the scenario again at the end, re-stamped to continue the "
                             "clock, until stopped")
    parser.add_argument("--scene-init-period", type=float, default=1.0, metavar="S",
                        help="re-send the SceneInit (and the run's truth) every S seconds of "
                             "wall time, for late joiners; 0: once (default: %(default)s)")
    parser.add_argument("--lookahead", type=positive, default=1.0, metavar="S",
                        help="simulated seconds the simulation computes before the first message "
                             "goes out, and runs ahead of the wall clock at most "
                             "(default: %(default)s)")
    parser.add_argument("--late-ms", type=float, default=5.0, metavar="MS",
                        help="a message published more than MS after it was due counts as late "
                             "(default: %(default)s)")
    transport.add_wait_arguments(parser, "the run starts")
    for suffix, name in OUTPUTS.items():
        parser.add_argument(f"--output-{name.replace('_', '-')}", dest=f"output_{name}",
                            default=suffix, metavar="KEY",
                            help=f"key below the namespace for {suffix} (default: %(default)s)")
    add_node_arguments(parser, "sim")


@dataclass(frozen=True)
class _Item:
    """One message from the producer thread, with the pass it belongs to."""

    pass_index: int
    suffix: str
    truth: bool
    message: messages.Message
    t_sim_s: float  # simulated time since the first pass began (s)


@dataclass(frozen=True)
class _Failed:
    """The producer thread's simulation raised; ``text`` says what."""

    text: str


_DONE = object()  # the producer thread's end of the run


class _Producer(threading.Thread):
    """Runs the simulation (one pass, or passes until stopped) into a queue, at most
    ``lookahead_s`` simulated seconds ahead of what the publisher has taken (:meth:`took`).
    :attr:`ready` is set once it is that far ahead, or the run has ended."""

    def __init__(self, make_sim: Callable[[], Simulation], first: Simulation, loop: bool,
                 lookahead_s: float, stop: threading.Event) -> None:
        super().__init__(name="simulation", daemon=True)
        self.queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self.ready = threading.Event()
        self._make, self._first, self._loop, self._halt = make_sim, first, loop, stop
        self._lookahead_s = lookahead_s
        self._ahead = threading.Condition()
        self._taken_s = 0.0  # simulated time (s, over all passes) of the last item taken

    def took(self, item: _Item) -> None:
        """The publisher has taken ``item``: the simulation may run on."""
        with self._ahead:
            self._taken_s = item.t_sim_s
            self._ahead.notify()

    def _put(self, item: _Item) -> bool:
        """Queue ``item`` once it is no more than the lookahead ahead; False when stopped."""
        with self._ahead:
            while item.t_sim_s - self._taken_s > self._lookahead_s and not self._halt.is_set():
                self.ready.set()
                self._ahead.wait(0.1)
        self.queue.put(item)
        return not self._halt.is_set()

    def run(self) -> None:
        from graspstate.services.sim.runner import run_messages
        from graspstate.services.sim.scene import TIMESTEP_S

        pass_index, base_s = 0, 0.0
        sim = self._first
        try:
            while not self._halt.is_set():
                stream = run_messages(sim)
                try:
                    start_ns: int | None = None
                    for m in stream:
                        start_ns = m.message.stamp_ns if start_ns is None else start_ns
                        t_s = base_s + (m.message.stamp_ns - start_ns) * 1e-9
                        if not self._put(_Item(pass_index, m.suffix, m.truth, m.message, t_s)):
                            return
                finally:
                    stream.close()
                if not self._loop:
                    break
                pass_index += 1
                base_s += sim.duration_s + TIMESTEP_S
                sim = self._make()
        except Exception as exc:  # any failure of the run: reported by the publisher, exit 1
            self.queue.put(_Failed(f"the simulation failed: {type(exc).__name__}: {exc}"))
        else:
            self.queue.put(_DONE)
        finally:
            self.ready.set()


@dataclass
class _Clock:
    """Due times and the re-stamping of looped passes (see the module docstring)."""

    speed: float
    step_ns: int  # the physics step: stamps stay on its grid
    t0: float | None = None  # wall time (s, perf_counter) of the first message
    s0: int = 0  # its stamp (ns)
    pass_index: int = 0
    shift_ns: int = 0  # added to the stamps of the current pass
    last_stamp_ns: int = 0
    seq_base: dict[str, int] = field(default_factory=dict)  # per key, added to the seq
    next_seq: dict[str, int] = field(default_factory=dict)

    def restamp(self, item: _Item, now: float) -> messages.Message:
        """The message as published: pass 0 unchanged, later passes shifted (stamp and seq)."""
        msg = item.message
        if self.t0 is None:
            self.t0, self.s0 = now, msg.stamp_ns
        elif item.pass_index != self.pass_index:  # a new pass: due now, after the last stamp
            self.pass_index = item.pass_index
            step = self.step_ns
            elapsed_ns = round((now - self.t0) * self.speed * 1e9 / step) * step
            first = max(self.s0 + elapsed_ns, self.last_stamp_ns + step)
            self.shift_ns = first - msg.stamp_ns
            self.seq_base = dict(self.next_seq)
        key = _key(item)
        if self.pass_index > 0:
            msg = msgspec.structs.replace(msg, stamp_ns=msg.stamp_ns + self.shift_ns,
                                          seq=msg.seq + self.seq_base.get(key, 0))
        self.last_stamp_ns = max(self.last_stamp_ns, msg.stamp_ns)
        self.next_seq[key] = max(self.next_seq.get(key, 0), msg.seq + 1)
        return msg

    def due(self, stamp_ns: int) -> float:
        """Wall time (s, perf_counter) at which ``stamp_ns`` is due."""
        assert self.t0 is not None
        return self.t0 + (stamp_ns - self.s0) * 1e-9 / self.speed


def _key(item: _Item) -> str:
    """The item's key as this service names it: the suffix, ``truth/``-prefixed for truth."""
    return ("truth/" if item.truth else "") + item.suffix


def run(args: argparse.Namespace) -> int:
    from graspstate.services.sim.core import Simulation
    from graspstate.services.sim.runner import run_from_args

    try:
        if not (math.isfinite(args.scene_init_period) and args.scene_init_period >= 0.0):
            raise ValueError(f"--scene-init-period {args.scene_init_period}: expected >= 0 s")
        if not (math.isfinite(args.late_ms) and args.late_ms >= 0.0):
            raise ValueError(f"--late-ms {args.late_ms}: expected >= 0 ms")
        outputs = {suffix: getattr(args, f"output_{name}") for suffix, name in OUTPUTS.items()}
        for out in outputs.values():
            transport.check_key(transport.key(args.namespace, out))
        tokens = [transport.health_key(args.namespace, s)
                  for s in transport.comma_list(args.wait_for)]
        shell = ServiceShell(args, "sim")
        shell.flag.install()  # a signal while the scene builds stops the service, too
        scenario, config = run_from_args(args, namespace=args.namespace)
        sim = Simulation(scenario, config)  # a URDF or object MuJoCo cannot build: ValueError
    except (ValueError, FileNotFoundError, ShellError) as exc:
        log.error("graspstate service sim: %s", exc)
        return 2
    if shell.flag.is_set():
        return 0
    stop = threading.Event()  # the shell set a short GIL switch interval: pacing stays on time
    producer = _Producer(lambda: Simulation(scenario, config), sim, args.loop, args.lookahead,
                         stop)
    producer.start()  # the scene's renderer starts while the session opens
    result: list[int] = []
    try:
        with shell:
            pubs = {suffix: shell.publisher(out) for suffix, out in outputs.items()}
            for suffix in messages.TRUTH_KEYS:
                pubs["truth/" + suffix] = transport.declare_publisher(
                    shell.session, messages.truth_key(args.namespace, suffix))
            publisher = threading.Thread(
                target=lambda: result.append(_publish(shell, producer, pubs, tokens, args)),
                name="publisher", daemon=True)
            publisher.start()
            shell.serve()  # token and status until the run ends (flag set) or a signal
            stop.set()
            publisher.join(timeout=5.0)
    except ShellError as exc:
        log.error("graspstate service sim: %s", exc)
        return 2
    finally:
        stop.set()
        producer.join(timeout=5.0)
    return result[0] if result else 1  # no result: the publisher thread died


def _publish(shell: ServiceShell, producer: _Producer, pubs: dict[str, zenoh.Publisher],
             tokens: list[str], args: argparse.Namespace) -> int:
    """The publisher thread: wait for ``--wait-for``, then publish each message when due; set
    the shell's flag at the end (which ends ``serve``). Returns the exit code."""
    flag, counters = shell.flag, shell.counters
    try:
        found = transport.wait_for_services(shell.session, tokens, args.wait_timeout, stop=flag)
        if flag.is_set():
            return 0
        if not found:
            return 1
        while not producer.ready.wait(0.1):  # the simulation's head start
            if flag.is_set():
                return 0
        from graspstate.services.sim.scene import TIMESTEP_S

        clock = _Clock(speed=args.speed, step_ns=round(TIMESTEP_S * 1e9))
        late = _Lateness(shell, args.late_ms * 1e-3, args.speed)
        period = args.scene_init_period
        latched: dict[str, messages.Message] = {}
        next_latch = math.inf
        sent = 0
        while not flag.is_set():
            try:
                item = producer.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            if item is _DONE:
                log.info("run done: %d messages published over %d pass(es), %d of them more "
                         "than %g ms late (worst %.1f ms)", sent, clock.pass_index + 1,
                         late.count, args.late_ms, late.worst_s * 1e3)
                return 0
            if isinstance(item, _Failed):
                log.error("%s", item.text)
                return 1
            assert isinstance(item, _Item)
            producer.took(item)
            msg = clock.restamp(item, time.perf_counter())
            due = clock.due(msg.stamp_ns)
            while True:  # wait until due, re-sending the latched messages meanwhile
                now = time.perf_counter()
                if now >= next_latch:
                    for key, old in latched.items():
                        shell.publish(pubs[key], old)
                    next_latch = now + period
                if now >= due or flag.wait(min(due, next_latch) - now):
                    break
            if flag.is_set():
                return 0
            key = _key(item)
            pub = pubs.get(key)
            if pub is None:
                log.error("the simulation produced `%s`, which this service does not publish",
                          key)
                return 1
            now = time.perf_counter()
            counters.receive(str(pub.key_expr), now)
            shell.publish(pub, msg)
            sent += 1
            late.record(time.perf_counter() - due, now)
            if period > 0.0 and key in LATCHED:
                latched[key] = msg
                next_latch = min(next_latch, now + period)
        return 0
    except zenoh.ZError as exc:  # the session closed under a put (shutdown)
        if not flag.is_set():
            log.error("publishing failed: %s", exc)
            return 1
        return 0
    finally:
        shell.state = "stopping"
        flag.set()


class _Lateness:
    """Counts how late messages go out (s after due): every lateness is a latency sample of the
    shell's counters, one above ``late_s`` also a rejection ``late``; warns at most once a
    second while messages are late."""

    def __init__(self, shell: ServiceShell, late_s: float, speed: float) -> None:
        self._counters, self._late_s, self._speed = shell.counters, late_s, speed
        self.count, self.worst_s = 0, 0.0  # over the whole run
        self._warned_at = -math.inf
        self._since_warning, self._worst_since_s = 0, 0.0

    def record(self, lateness_s: float, now: float) -> None:
        lateness_s = max(0.0, lateness_s)
        self._counters.latency(lateness_s)
        if lateness_s <= self._late_s:
            return
        self._counters.reject("late")
        self.count += 1
        self.worst_s = max(self.worst_s, lateness_s)
        self._since_warning += 1
        self._worst_since_s = max(self._worst_since_s, lateness_s)
        if now - self._warned_at >= 1.0:
            log.warning("%d message(s) published late, up to %.1f ms: the simulation runs slower "
                        "than %g x real time", self._since_warning, self._worst_since_s * 1e3,
                        self._speed)
            self._warned_at, self._since_warning, self._worst_since_s = now, 0, 0.0
