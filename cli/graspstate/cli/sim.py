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
import sys
from pathlib import Path

_BAR = 30


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # MuJoCo (the sim extra); the run's flags are shared with `graspstate service sim`.
    from graspstate.services.sim.runner import add_run_arguments

    add_run_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="MCAP file to write")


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


def run(args: argparse.Namespace) -> int:
    # Imported here: MuJoCo and the models load only when a simulation actually runs.
    from graspstate.services.sim.core import Simulation
    from graspstate.services.sim.experiment_checks import check_experiment
    from graspstate.services.sim.runner import TruthCollector, run_from_args, run_to_recording

    try:
        scenario, config = run_from_args(args)
    except (ValueError, FileNotFoundError) as exc:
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
