"""``graspstate service fusion``: the EKF as a process, an estimate at every joint state.

Reads (keys below the namespace, each a ``--input-*`` flag): ``hand/joint_state`` (JointState),
``scene/init`` (SceneInit: starts a run), ``camera/info`` (CameraInfo), ``vision/features``
(FeatureSet). Asks: ``kinematics/query`` and ``torque/query`` (the kinematics and torque
services) for the contacts of each fusion step, unless ``--contacts local`` computes them here.
Writes: ``fusion/estimate`` (GraspEstimate, ``mode`` = ``--estimator``) at every accepted joint
state, and again, flagged ``corrected``, for every joint state a late feature set re-ran (the
last estimate published for a stamp is the best one). Queryable: ``fusion/view`` answers a
ViewQuery with the estimate in force at an image's capture time (for the vision service's
rendered view). Status ``NS/status/<node>``, progress ``NS/progress/<node>``, liveliness
``NS/health/<node>``.

Inputs are handled one at a time in arrival order on the main thread
(:mod:`graspstate.services.shell`); the estimator core is
:class:`graspstate.services.fusion.core.FusionCore`. A message that does not decode, a joint
state out of order, a feature set too old, a step whose contact query fails: counted under
``rejected`` by reason, logged (once per reason per second at most), the estimate unchanged.
Exit 2 with one line on a bad ``--estimator`` or configuration.
"""

from __future__ import annotations

import argparse
import threading
import time

from graspstate.common import messages
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.contact_source import ContactSourceError
from graspstate.common.estimation.estimator import Mode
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

    keys = {name: shell.key(getattr(args, f"input_{name}"))
            for name in ("joint_state", "scene", "camera_info", "features")}
    kinds: dict[str, type[messages.Message]] = {
        keys["joint_state"]: messages.JointState, keys["scene"]: messages.SceneInit,
        keys["camera_info"]: messages.CameraInfo, keys["features"]: messages.FeatureSet}
    estimates = shell.publisher(args.output_estimate, block=True)
    shell.queryable(args.output_view, answer_view)
    if not mode.uses_vision:  # no camera input: nothing to subscribe to, nothing to count
        kinds = {k: v for k, v in kinds.items()
                 if v not in (messages.CameraInfo, messages.FeatureSet)}
    for key in kinds:
        shell.subscribe(key)
    warn = _Throttled()
    log.info("fusion %s: %s contacts", mode.value, args.contacts)
    for item in shell.inputs():
        stamp = 0
        try:
            msg: messages.Message = messages.decode(kinds[item.key], item.data)
            stamp = msg.stamp_ns
            with lock:
                handled = _dispatch(core, item, msg)
        except messages.MessageError as exc:
            handled = Handled(rejected="bad_message")
            warn.warn("bad_message", f"{item.key}: {exc}")
        except ContactSourceError as exc:
            handled = Handled(rejected="contacts_unavailable")
            warn.warn("contacts_unavailable", f"step at {stamp} ns not fused: {exc}")
        for est in handled.estimates:
            shell.publish(estimates, est)
        if handled.rejected == "source_not_fused":  # another source's sets on the same key
            log.debug("%s at %d ns: %s", item.key, stamp, handled.rejected)
        elif handled.rejected is not None:
            warn.warn(handled.rejected, f"{item.key} at {stamp} ns rejected: {handled.rejected}")
        shell.handled(item, stamp, rejected=handled.rejected)
    return 0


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
