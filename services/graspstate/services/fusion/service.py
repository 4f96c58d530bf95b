"""``graspstate service fusion``: the EKF as a process, an estimate at every joint state.

Reads (keys below the namespace, each a ``--input-*`` flag): ``hand/joint_state`` (JointState),
``scene/init`` (SceneInit: starts a run), ``camera/info`` (CameraInfo), ``vision/features``
(FeatureSet). Asks: ``kinematics/query`` and ``torque/query`` (the kinematics and torque
services) for the contacts of each fusion step, unless ``--contacts local`` computes them here.
Writes: ``fusion/estimate`` (GraspEstimate, ``mode`` = ``--estimator``) at every accepted joint
state, and again, flagged ``corrected``, for every joint state a late feature set re-ran (the
last estimate published for a stamp is the best one). Queryable: ``fusion/view`` answers a
ViewQuery with the estimate in force at an image's capture time (for the vision service's
rendered view) once that view is final: the joint states have reached the capture time and
the feature sets the query names have been handled (``--view-wait`` at most, 0: no wait;
:meth:`~graspstate.services.fusion.core.FusionCore.view_ready`). Status
``NS/status/<node>``, progress ``NS/progress/<node>``, liveliness ``NS/health/<node>``.

Inputs are handled one at a time in arrival order on the main thread
(:mod:`graspstate.services.shell`); the estimator core is
:class:`graspstate.services.fusion.core.FusionCore`. With ``--interim`` a fusion step runs on a
worker thread while the main thread publishes interim (predicted) estimates for the joint
states arriving meanwhile and keeps every input in a backlog; the step's and the backlog's
estimates follow, those replacing an interim one flagged ``corrected`` (:class:`_Loop`). The
core still sees one input at a time in arrival order. A message that does not decode, a joint
state out of order, a feature set too old, a step whose contact query fails: counted under
``rejected`` by reason, logged (once per reason per second at most), the estimate unchanged.
Exit 2 with one line on a bad ``--estimator`` or configuration.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import msgspec

from graspstate.common import messages, realtime
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contact_source import ContactSourceError
from graspstate.common.estimation.estimator import Mode
from graspstate.common.estimation.interim import Extrapolator
from graspstate.common.log import get_logger
from graspstate.services.fusion.core import FusionCore, Handled
from graspstate.services.fusion.remote_contacts import Queriers, RemoteContacts
from graspstate.services.shell import (
    Input,
    ServiceShell,
    ShellError,
    add_key_arguments,
    add_node_arguments,
)

log = get_logger("fusion")

INPUTS = {"joint_state": "hand/joint_state", "scene": "scene/init", "camera_info": "camera/info",
          "features": "vision/features", "kinematics": "kinematics/query",
          "torque": "torque/query"}
OUTPUTS = {"estimate": "fusion/estimate", "view": "fusion/view"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_node_arguments(parser, "fusion")
    parser.add_argument("--estimator", default=Mode.JOINTS_TORQUE.value, metavar="MODE",
                        help="what to fuse: " + ", ".join(m.value for m in Mode)
                             + " (default: %(default)s)")
    parser.add_argument("--contacts", choices=("remote", "local"), default="remote",
                        help="ask the kinematics and torque services (remote, default) or "
                             "compute the contacts in this process (local)")
    parser.add_argument("--query-timeout", type=float, default=2.0, metavar="S",
                        help="how long a contact query may take before the step is rejected "
                             "(default: %(default)s s)")
    parser.add_argument("--estimate-contacts", choices=("fused", "every", "none"),
                        default="fused",
                        help="which estimates list their contacts: those of fusion steps "
                             "(default), every one (a predicted estimate repeats the last "
                             "step's), or none")
    parser.add_argument("--interim", action=argparse.BooleanOptionalAction, default=False,
                        help="run fusion steps on a worker thread and publish an interim "
                             "(predicted) estimate at once for each joint state that arrives "
                             "while one runs, the fused ones after it flagged corrected "
                             "(default: off; measured in docs/results.md, pipeline issue)")
    parser.add_argument("--view-wait", type=float, default=1.0, metavar="S",
                        help="how long a view query may wait for the joint states and the "
                             "feature sets it names before it is answered as things stand "
                             "(default: %(default)s s, 0: no wait; below the vision stage's "
                             "--query-timeout)")
    add_key_arguments(parser, INPUTS, OUTPUTS)


class _Throttled:
    """Log a warning per reason at most once per second (a burst of bad input is one line)."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}

    def warn(self, reason: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(reason, -1e9) >= 1.0:
            self._last[reason] = now
            log.warning("%s", text)


def run(args: argparse.Namespace) -> int:
    try:
        mode = Mode.parse(args.estimator)
        config: EkfConfig = args.estimator_config or EkfConfig()
        if not args.query_timeout > 0:
            raise ValueError(f"--query-timeout is {args.query_timeout}, expected > 0")
        if not 0 <= args.view_wait < float("inf"):
            raise ValueError(f"--view-wait is {args.view_wait}, expected a finite S >= 0")
        with ServiceShell(args, "fusion") as shell:
            return _serve(args, shell, mode, config)
    except (ValueError, ShellError) as exc:
        log.error("%s", exc)
        return 2


def _serve(args: argparse.Namespace, shell: ServiceShell, mode: Mode, config: EkfConfig) -> int:
    factory = None
    if args.contacts == "remote":
        factory = Queriers(shell.session, shell.key(args.input_kinematics),
                           shell.key(args.input_torque), timeout_s=args.query_timeout).factory()
    contacts = {"fused": "fused", "every": True, "none": False}[args.estimate_contacts]
    core = FusionCore(mode, config, factory, contact_messages=contacts)  # type: ignore[arg-type]
    lock = threading.Lock()  # the view queryable reads the history on a Zenoh thread

    def answer_view(payload: bytes) -> bytes:
        query = messages.decode(messages.ViewQuery, payload)
        with lock:
            return messages.encode(core.view(query))

    def view_ready(payload: bytes) -> bool:
        query = messages.decode(messages.ViewQuery, payload)
        # Not blocking: on a Zenoh thread this must not wait out a step (its contact replies
        # may need that very thread); a busy core holds the query, the main loop answers it.
        if not lock.acquire(blocking=False):
            return False
        try:
            return core.view_ready(query)
        finally:
            lock.release()

    keys = {name: shell.key(getattr(args, f"input_{name}"))
            for name in ("joint_state", "scene", "camera_info", "features")}
    kinds: dict[str, type[messages.Message]] = {
        keys["joint_state"]: messages.JointState, keys["scene"]: messages.SceneInit,
        keys["camera_info"]: messages.CameraInfo, keys["features"]: messages.FeatureSet}
    estimates = shell.publisher(args.output_estimate, block=True)
    shell.queryable(args.output_view, answer_view, ready=view_ready, max_wait_s=args.view_wait)
    if not mode.uses_vision:  # no camera input: nothing to subscribe to, nothing to count
        kinds = {k: v for k, v in kinds.items()
                 if v not in (messages.CameraInfo, messages.FeatureSet)}
    for key in kinds:
        shell.subscribe(key)
    log.info("fusion %s: %s contacts%s", mode.value, args.contacts,
             ", interim estimates" if args.interim else "")
    _Loop(shell, core, kinds, estimates, lock, interim=args.interim).run()
    return 0


class _Loop:
    """The main loop: inputs in arrival order through the core, estimates published.

    With ``interim``, a fusion step runs on a worker thread (its time is mostly the wait for the
    contact queries) while the main thread publishes an interim estimate for that joint state
    and for every one arriving meanwhile (:mod:`graspstate.common.estimation.interim`; only the
    newest when several are queued), keeping them (and every other input) in a backlog. When
    the step is done, its estimates and then the backlog's, stepped by the core in arrival
    order, are published; those whose stamp had an interim estimate are flagged ``corrected``.
    The core sees exactly the inputs and order it would without interim estimates, so the last
    estimate per stamp is unchanged.
    """

    DONE = "@fusion/step-done"  # the worker's wake-up (not a Zenoh key)

    def __init__(self, shell: ServiceShell, core: FusionCore,
                 kinds: dict[str, type[messages.Message]], estimates: Any,
                 lock: threading.Lock, *, interim: bool) -> None:
        self.shell, self.core, self.kinds, self.estimates = shell, core, kinds, estimates
        self.lock, self.interim = lock, interim
        self.warn = _Throttled()
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="fusion-step")
        self.job: Future[Handled] | None = None
        self.job_item: tuple[Input, int] | None = None
        self.extrapolator: Extrapolator | None = None
        # (input, decoded message, or None for one that did not decode), in arrival order
        self.backlog: deque[tuple[Input, messages.Message | None]] = deque()
        self.interim_stamps: set[int] = set()

    def _answer_views(self) -> None:
        # The view queries waiting for this input (FusionCore.view_ready); not while a step
        # runs on the worker: it holds the core, and the main thread must stay free.
        if self.job is None and self.shell.held_queries:
            self.shell.answer_held()

    def run(self) -> None:
        try:
            for item in self.shell.inputs(idle=self._answer_views):
                if item.key == self.DONE:
                    self._finish()
                    self._answer_views()
                    continue
                msg: messages.Message | None
                try:
                    msg = messages.decode(self.kinds[item.key], item.data)
                except messages.MessageError as exc:
                    self.warn.warn("bad_message", f"{item.key}: {exc}")
                    msg = None
                if self.job is not None:
                    self._meanwhile(item, msg)
                else:
                    self._process(item, msg)
                    self._answer_views()
        finally:
            # Shutting down during a step: its result and the backlog are still published
            # (each input counted once), stepped here without a worker.
            self.interim = False
            if self.job is not None and self.job.exception() is None:  # waits for the step
                self._finish()
            self.pool.shutdown(wait=True)

    def _meanwhile(self, item: Input, msg: messages.Message | None) -> None:
        if isinstance(msg, messages.SceneInit):
            # A new run may start behind it: no interim estimates from the old run's state.
            self.extrapolator = None
        # Only the newest joint state gets an interim estimate: with more inputs queued this
        # one is stale already, and skipping it keeps the main thread from falling behind
        # (the extrapolator predicts the next one over the longer interval).
        if isinstance(msg, messages.JointState) and self.shell.queue_depth() == 0:
            self._interim(msg)
        self.backlog.append((item, msg))

    def _interim(self, js: messages.JointState) -> None:
        if self.extrapolator is None or js.stamp_ns in self.interim_stamps:
            return
        est = self.extrapolator.step(js)
        if est is not None:
            self.shell.publish(self.estimates, est)
            self.interim_stamps.add(est.stamp_ns)

    def _process(self, item: Input, msg: messages.Message | None) -> None:
        if msg is None:
            self.shell.handled(item, 0, rejected="bad_message")
            return
        # A step goes to the worker only when the loop has caught up (nothing queued, no
        # backlog): behind, the interim estimates would be stale at once and their cost
        # (a prediction and a message each, the fused estimates published twice) would only
        # put the loop further behind; it then steps as without them until it catches up.
        caught_up = not self.backlog and self.shell.queue_depth() == 0
        if (self.interim and caught_up and isinstance(msg, messages.JointState)
                and self.core.fusion_due(msg)):
            self.extrapolator = self.core.extrapolator()
            self._interim(msg)
            self.job_item = (item, msg.stamp_ns)
            self.job = self.pool.submit(self._handle, item, msg)
            self.job.add_done_callback(lambda _: self.shell.post(self.DONE))
            return
        self._publish(item, msg.stamp_ns, self._handle(item, msg))

    def _finish(self) -> None:
        assert self.job is not None and self.job_item is not None
        handled, (item, stamp) = self.job.result(), self.job_item
        self.job = self.job_item = self.extrapolator = None
        if handled.rejected is not None:
            # Not stepped (e.g. the contact services did not answer): its interim estimate
            # stays the last one of its stamp, flagged interim.
            self.interim_stamps.discard(stamp)
        self._publish(item, stamp, handled)
        while self.backlog and self.job is None:
            self._process(*self.backlog.popleft())

    def _handle(self, item: Input, msg: messages.Message) -> Handled:
        try:
            with self.lock:
                handled = _dispatch(self.core, item, msg)
            if isinstance(msg, messages.SceneInit) and handled.rejected is None:
                realtime.freeze_heap()  # the new run's models are loaded (common.realtime)
            return handled
        except ContactSourceError as exc:
            self.warn.warn("contacts_unavailable", f"step at {msg.stamp_ns} ns not fused: {exc}")
            return Handled(rejected="contacts_unavailable")

    def _publish(self, item: Input, stamp: int, handled: Handled) -> None:
        for est in handled.estimates:
            if est.stamp_ns in self.interim_stamps and "corrected" not in est.flags:
                est = msgspec.structs.replace(est, flags=[*est.flags, "corrected"])
            self.interim_stamps.discard(est.stamp_ns)
            self.shell.publish(self.estimates, est)
        if handled.rejected == "source_not_fused":  # another source's sets on the same key
            log.debug("%s at %d ns: %s", item.key, stamp, handled.rejected)
        elif handled.rejected is not None:
            self.warn.warn(handled.rejected,
                           f"{item.key} at {stamp} ns rejected: {handled.rejected}")
        self.shell.handled(item, stamp, rejected=handled.rejected)


def _dispatch(core: FusionCore, item: Input, msg: messages.Message) -> Handled:
    if isinstance(msg, messages.JointState):
        run = core.run
        source = getattr(run.filter, "contacts", None) if run is not None else None
        if isinstance(source, RemoteContacts):
            source.stamp_ns = msg.stamp_ns
        return core.on_joint_state(msg)
    if isinstance(msg, messages.SceneInit):
        return core.on_scene(msg)
    if isinstance(msg, messages.CameraInfo):
        return core.on_camera_info(item.key.rsplit("/", 1)[0], msg)
    if isinstance(msg, messages.FeatureSet):
        return core.on_features(msg)
    return Handled(rejected="unexpected")
