"""Run a scenario: its messages as one stamped stream, written to MCAP or published live.

:func:`run_messages` yields a run's messages as :class:`RunMessage` (key suffix, message, whether
it is truth) in stamp order; :func:`run_to_recording` writes them to an MCAP recording
(``graspstate sim``), :mod:`graspstate.services.sim.service` publishes them onto Zenoh in real
time (``graspstate service sim``). Both commands take the same flags (:func:`add_run_arguments`)
and build the run from them with the same code (:func:`run_from_args`).

Keys (namespace ``graspstate`` by default), with their message types:

- ``scene/init`` (SceneInit): once, at the first stamp;
- ``hand/joint_state`` (JointState): measured joints (bias + noise) and torques, at the joint rate;
- ``camera/info`` (CameraInfo) and ``camera/image`` (Image, JPEG): at the camera rate, same stamp;
- ``truth/<ns>/run`` (RunTruth): once, what this run's variant and realism draws are;
- ``truth/<ns>/ground_truth`` (GroundTruth): the object pose in P, true joints, biases, touching
  links. Truth keys lie outside the namespace: no estimator-side ``<ns>/**`` subscription sees
  them.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from graspstate.common.log import get_logger
from graspstate.common.messages import GroundTruth, Message, SceneInit, truth_key, truth_suffix
from graspstate.common.recording import RecordingWriter
from graspstate.services.sim import scenarios
from graspstate.services.sim.core import SimConfig, Simulation
from graspstate.services.sim.scenarios import Scenario

_LOG = get_logger("sim")

Progress = Callable[[float, float], None]  # (simulated s, total s)
# Called after each message is written, while the simulation state is that of the message.
Observer = Callable[[Simulation, str, Message], None]


class RunMessage(NamedTuple):
    """One message of a run: ``suffix`` is its key below the namespace (``hand/joint_state``,
    a :data:`~graspstate.common.messages.KEYS` entry) or, when ``truth``, below
    ``truth/<ns>/`` (``ground_truth``, ``run``: :data:`~graspstate.common.messages.TRUTH_KEYS`)."""

    suffix: str
    message: Message
    truth: bool

    def key(self, namespace: str) -> str:
        """The full key in ``namespace``: ``NS/suffix`` or ``truth/NS/suffix``."""
        return truth_key(namespace, self.suffix) if self.truth else f"{namespace}/{self.suffix}"


def run_messages(sim: Simulation) -> Generator[RunMessage, None, None]:
    """Every message of ``sim``'s run (iterate once), in stamp order (for equal stamps: scene,
    joints, truth, camera info, image), keyed by suffix so a caller can place them in any
    namespace or remap them. Closing the generator early closes the simulation's renderer."""
    ns = sim.config.namespace
    prefix = ns + "/"
    with contextlib.closing(sim.messages()) as stream:
        for key, msg in stream:
            truth = truth_suffix(key)
            if truth is not None and key == truth_key(ns, truth):
                yield RunMessage(truth, msg, True)
            elif key.startswith(prefix):
                yield RunMessage(key[len(prefix):], msg, False)
            else:  # the simulation keys everything below its namespace or truth/<ns>/
                raise RuntimeError(f"simulation key `{key}` is outside namespace `{ns}`")


@dataclass(frozen=True)
class RunStats:
    """What one run produced: message count, simulated and wall-clock seconds, file size."""

    messages: int
    sim_s: float
    wall_s: float
    bytes: int

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s if self.wall_s > 0.0 else float("inf")


class TruthCollector:
    """An :data:`Observer` that keeps a run's ground truth and start stamp, for the
    experiment's checks (:func:`graspstate.services.sim.experiment_checks.check_experiment`)."""

    def __init__(self) -> None:
        self.samples: list[GroundTruth] = []
        self.start_ns = 0

    def __call__(self, sim: Simulation, key: str, msg: Message) -> None:
        if isinstance(msg, GroundTruth):
            self.samples.append(msg)
        elif isinstance(msg, SceneInit):
            self.start_ns = msg.stamp_ns


def run_to_recording(scenario_name: str, out: Path, config: SimConfig,
                     progress: Progress | None = None, progress_every_s: float = 0.25,
                     observer: Observer | None = None,
                     simulation: Simulation | None = None) -> RunStats:
    """Simulate ``scenario_name`` with ``config`` and write every message to ``out`` (MCAP);
    ``simulation`` (built from the same scenario and config) lets a caller keep its state."""
    sim = simulation or Simulation(scenarios.get(scenario_name), config)
    ns = sim.config.namespace
    t0 = time.perf_counter()
    count = 0
    next_report = 0
    every_steps = max(1, round(progress_every_s * sim.n_steps / sim.duration_s))
    # closing(): if a write raises, the generator's finally still closes the renderer.
    with RecordingWriter(out) as writer, contextlib.closing(run_messages(sim)) as stream:
        for item in stream:
            key = item.key(ns)
            writer.write(key, item.message)
            count += 1
            if observer is not None:
                observer(sim, key, item.message)
            if progress is not None and sim.step_index >= next_report:
                next_report = sim.step_index + every_steps
                if sim.step_index < sim.n_steps:  # the end is reported once, below
                    progress(sim.time_s, sim.duration_s)
    if progress is not None:
        progress(sim.duration_s, sim.duration_s)
    wall = time.perf_counter() - t0
    stats = RunStats(count, sim.duration_s, wall, out.stat().st_size)
    _LOG.info("%s: %d messages, %.1f s simulated in %.1f s (%.2fx real time), %.2f MB -> %s",
              scenario_name, count, stats.sim_s, wall, stats.real_time_factor,
              stats.bytes / 1e6, out)
    return stats


# ------------------------------------------------------------------ the run's flags, shared
def _offset(text: str) -> tuple[float, float, float, float, float, float]:
    """``DX,DY,DZ,RX,RY,RZ`` in mm and degrees -> metres and radians."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not six numbers DX,DY,DZ,RX,RY,RZ") from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not six finite numbers DX,DY,DZ,RX,RY,RZ")
    dx, dy, dz = (v * 1e-3 for v in values[:3])
    rx, ry, rz = (math.radians(v) for v in values[3:])
    return dx, dy, dz, rx, ry, rz


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags that say which run to simulate, shared by ``graspstate sim`` and ``graspstate
    service sim`` (:func:`run_from_args` reads them): SCENARIO or ``--scenario FILE.yaml``,
    ``--hand``, ``--object``, ``--duration`` (s), ``--seed``, ``--variant``, ``--realism``,
    ``--joint-rate`` and ``--camera-rate`` (Hz), ``--init-offset`` (mm, deg), ``--no-camera``,
    ``--slip-at`` (s) and ``--slip-mm`` (mm)."""
    names = scenarios.SCENARIO_NAMES
    parser.add_argument("scenario", nargs="?", choices=names, default=None,
                        metavar="SCENARIO",
                        help="one of the paper's experiments, written for the project hand: "
                             f"{', '.join(names)} (or give --scenario FILE.yaml)")
    parser.add_argument("--scenario", dest="scenario_file", type=Path, default=None,
                        metavar="FILE.yaml",
                        help="a scenario defined as data (format: docs/own_hand.md); exactly "
                             "one of SCENARIO and --scenario")
    parser.add_argument("--hand", default=None, metavar="URDF|NAME",
                        help="the simulated hand: a URDF file or a shipped hand's name "
                             "(default: the scenario file's hand, else the project hand)")
    parser.add_argument("--object", dest="object_name", default=None, metavar="NAME|DIR",
                        help="replace the scenario's object: a shipped name, an object folder "
                             "or a user-data object name")
    parser.add_argument("--duration", type=positive, default=None,
                        help="simulated seconds (default: the scenario's; the paper's: 20 s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="sensor noise, bias and realism seed (default 0)")
    parser.add_argument("--variant", type=int, default=0, metavar="K",
                        help="true-motion variant: 0 = the experiment as written (default), "
                             "K > 0 draws placement, closing speed, posture and in-hand motion")
    parser.add_argument("--realism", default="paper", metavar="LEVEL",
                        help="model mismatch and sensor realism: none, paper (default), harsh, "
                             "or LEVEL:KNOB for one knob of a level (e.g. paper:elastic_joints)")
    parser.add_argument("--joint-rate", type=positive, default=200.0,
                        help="joint state rate in Hz, a divisor of 1000 (default 200)")
    parser.add_argument("--camera-rate", type=positive, default=10.0,
                        help="camera frame rate in Hz (default 10)")
    parser.add_argument("--init-offset", type=_offset, default=None, metavar="DX,DY,DZ,RX,RY,RZ",
                        help="initial-estimate error in the palm frame: translation (mm) and "
                             "rotation vector (deg), applied to the true start pose; default: the "
                             "experiment's (ketchup: 20 mm up; pen: 5 mm, 8 deg; others: none)")
    parser.add_argument("--no-camera", action="store_true", help="no images (faster)")
    parser.add_argument("--slip-at", type=positive, default=None, metavar="S",
                        help="at S seconds push the held object along gravity until it has "
                             "slipped --slip-mm in the grasp (a disturbance the estimator is not "
                             "told about)")
    parser.add_argument("--slip-mm", type=positive, default=20.0,
                        help="how far the object slips (default 20 mm)")


def run_from_args(args: argparse.Namespace,
                  namespace: str = "graspstate") -> tuple[Scenario, SimConfig]:
    """The scenario and the checked configuration the :func:`add_run_arguments` flags in
    ``args`` describe, keyed below ``namespace``. Raises ValueError (also ScenarioFileError,
    UrdfError, ObjectModelError) or FileNotFoundError with a one-line message."""
    from graspstate.services.sim.driver import DriverConfig
    from graspstate.services.sim.events import SlipEvent

    scenario, hand_urdf = _scenario_and_hand(args)
    slip = (None if args.slip_at is None
            else SlipEvent(t_s=args.slip_at, distance_m=args.slip_mm * 1e-3))
    config = SimConfig(duration_s=args.duration, seed=args.seed, variant=args.variant,
                       realism=args.realism, camera=not args.no_camera,
                       init_offset=args.init_offset, slip=slip, hand_urdf=hand_urdf,
                       namespace=namespace,
                       driver=DriverConfig(joint_rate_hz=args.joint_rate,
                                           camera_rate_hz=args.camera_rate))
    config.check()
    return scenario, config


def _scenario_and_hand(args: argparse.Namespace) -> tuple[Scenario, Path]:
    """The scenario to run and the hand's URDF, from the arguments (see :func:`run_from_args`)."""
    from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel, resolve_hand_urdf
    from graspstate.services.sim.scenario_files import (
        check_joints,
        load_scenario,
        object_id,
        scenario_hand,
    )

    if (args.scenario is None) == (args.scenario_file is None):
        raise ValueError("give exactly one of SCENARIO (a name: "
                         f"{', '.join(scenarios.SCENARIO_NAMES)}) and --scenario FILE.yaml")
    given = None if args.hand is None else resolve_hand_urdf(args.hand, files_first=True)
    if args.scenario_file is not None:
        hand = HandModel.from_urdf(given or scenario_hand(args.scenario_file))
        return load_scenario(args.scenario_file, hand, args.object_name), hand.urdf_path
    hand = HandModel.from_urdf(given or DEFAULT_HAND_URDF)
    scenario = scenarios.get(args.scenario)
    check_joints(scenario, hand)
    if args.object_name is not None:
        scenario = dataclasses.replace(scenario, object_name=object_id(args.object_name))
    return scenario, hand.urdf_path
