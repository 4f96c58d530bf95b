"""``graspstate sim SCENARIO|--scenario FILE.yaml --out R.mcap``: simulate an experiment.

``SCENARIO`` names one of the paper's five experiments (written for the project hand);
``--scenario FILE.yaml`` runs a scenario defined as data
(:mod:`graspstate.services.sim.scenario_files`: hand, object, poses, keyframes), for any hand.
``--hand URDF|NAME`` simulates another hand (a URDF file or a shipped hand's name, e.g.
``tripod3``): a scenario file's joints, or a named scenario's, must be the hand's (else an error
naming the joint). ``--object NAME|DIR`` replaces the scenario's object (a shipped name, an
object folder, or an object added with ``graspstate models add-object``), placed at the
scenario's object pose.

Writes what a hand driver and a camera would publish (joint states with bias and noise, torques,
JPEG images with camera info, the scene's initial estimate) plus the simulator's ground truth
(on ``truth/<ns>/...``), to an MCAP recording. A progress bar goes to stderr.

``--variant K`` changes what happens (placement, closing speed, posture, in-hand motion; K = 0 is
the shipped run), ``--seed`` the sensor noise, biases and realism draws, ``--realism`` how far the
world and sensors are from the estimator's models (default ``paper``). After the run the
experiment's checks judge it; a run that is not a valid experiment (object dropped, motion
missing) is reported and exits 1 (the recording is kept, for a look).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from graspstate.common.models.hand import HandModel
    from graspstate.services.sim.scenarios import Scenario

_BAR = 30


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


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from graspstate.services.sim.scenarios import SCENARIO_NAMES  # MuJoCo: the sim extra

    parser.add_argument("scenario", nargs="?", choices=SCENARIO_NAMES, default=None,
                        metavar="SCENARIO",
                        help="one of the paper's experiments, written for the project hand: "
                             f"{', '.join(SCENARIO_NAMES)} (or give --scenario FILE.yaml)")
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
    parser.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    parser.add_argument("--duration", type=_positive, default=None,
                        help="simulated seconds (default: the scenario's; the paper's: 20 s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="sensor noise, bias and realism seed (default 0)")
    parser.add_argument("--variant", type=int, default=0, metavar="K",
                        help="true-motion variant: 0 = the experiment as written (default), "
                             "K > 0 draws placement, closing speed, posture and in-hand motion")
    parser.add_argument("--realism", default="paper", metavar="LEVEL",
                        help="model mismatch and sensor realism: none, paper (default), harsh, "
                             "or LEVEL:KNOB for one knob of a level (e.g. paper:elastic_joints)")
    parser.add_argument("--joint-rate", type=_positive, default=200.0,
                        help="joint state rate in Hz, a divisor of 1000 (default 200)")
    parser.add_argument("--camera-rate", type=_positive, default=10.0,
                        help="camera frame rate in Hz (default 10)")
    parser.add_argument("--init-offset", type=_offset, default=None, metavar="DX,DY,DZ,RX,RY,RZ",
                        help="initial-estimate error in the palm frame: translation (mm) and "
                             "rotation vector (deg), applied to the true start pose; default: the "
                             "experiment's (ketchup: 20 mm up; pen: 5 mm, 8 deg; others: none)")
    parser.add_argument("--no-camera", action="store_true", help="no images (faster)")
    parser.add_argument("--slip-at", type=_positive, default=None, metavar="S",
                        help="at S seconds push the held object along gravity until it has "
                             "slipped --slip-mm in the grasp (a disturbance the estimator is not "
                             "told about)")
    parser.add_argument("--slip-mm", type=_positive, default=20.0,
                        help="how far the object slips (default 20 mm)")


def _progress(done_s: float, total_s: float) -> None:
    frac = min(max(done_s / total_s, 0.0), 1.0)
    n = round(frac * _BAR)
    sys.stderr.write(f"\r[{'#' * n}{'.' * (_BAR - n)}] {100 * frac:5.1f}% "
                     f"{done_s:5.1f}/{total_s:.1f} s")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _fail(message: str) -> int:
    print(f"graspstate sim: error: {message}", file=sys.stderr)
    return 2


def _scenario_and_hand(args: argparse.Namespace) -> tuple[Scenario, HandModel]:
    """The scenario to run and the hand's model, from the arguments; ValueError (also
    ScenarioFileError, UrdfError, ObjectModelError) or FileNotFoundError with the message."""
    import dataclasses

    from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel, resolve_hand_urdf
    from graspstate.services.sim import scenarios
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
        return load_scenario(args.scenario_file, hand, args.object_name), hand
    hand = HandModel.from_urdf(given or DEFAULT_HAND_URDF)
    scenario = scenarios.get(args.scenario)
    check_joints(scenario, hand)
    if args.object_name is not None:
        scenario = dataclasses.replace(scenario, object_name=object_id(args.object_name))
    return scenario, hand


def run(args: argparse.Namespace) -> int:
    # Imported here: MuJoCo and the models load only when a simulation actually runs.
    from graspstate.services.sim.core import SimConfig, Simulation
    from graspstate.services.sim.driver import DriverConfig
    from graspstate.services.sim.events import SlipEvent
    from graspstate.services.sim.experiment_checks import check_experiment
    from graspstate.services.sim.runner import TruthCollector, run_to_recording

    try:
        scenario, hand = _scenario_and_hand(args)
    except (ValueError, FileNotFoundError) as exc:
        return _fail(str(exc))
    slip = (None if args.slip_at is None
            else SlipEvent(t_s=args.slip_at, distance_m=args.slip_mm * 1e-3))
    try:
        config = SimConfig(duration_s=args.duration, seed=args.seed, variant=args.variant,
                           realism=args.realism, camera=not args.no_camera,
                           init_offset=args.init_offset, slip=slip, hand_urdf=hand.urdf_path,
                           driver=DriverConfig(joint_rate_hz=args.joint_rate,
                                               camera_rate_hz=args.camera_rate))
        config.check()
    except ValueError as exc:
        return _fail(str(exc))
    if not args.out.parent.is_dir():
        return _fail(f"folder {args.out.parent} does not exist")
    try:
        sim = Simulation(scenario, config)
    except ValueError as exc:  # a URDF or object MuJoCo cannot build
        return _fail(str(exc))
    truth = TruthCollector()
    stats = run_to_recording(scenario.name, args.out, config, progress=_progress,
                             observer=truth, simulation=sim)
    print(f"{args.out}: {stats.messages} messages, {stats.sim_s:.1f} s simulated in "
          f"{stats.wall_s:.1f} s ({stats.real_time_factor:.2f}x real time), "
          f"{stats.bytes / 1e6:.2f} MB")
    if args.duration is not None and args.duration < sim.scenario.duration_s:
        print("(shorter than the experiment: its checks are skipped)")
        return 0
    problems = check_experiment(sim.scenario, truth.samples, truth.start_ns, sim.scene.hand)
    label = f"{scenario.name} variant {args.variant} seed {args.seed}"
    if problems:
        print(f"graspstate sim: {label} is not a valid experiment:", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return 1
    motion = ("the experiment's motion present" if sim.scenario.motion_check is not None
              else "touched by two links or more, lifted")
    print(f"{label}: a valid experiment (object held, {motion})")
    return 0
