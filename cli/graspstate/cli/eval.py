"""``graspstate eval R.mcap [R2.mcap ...] [--modes ...] [--json] [--record OUT.mcap]``.

Runs each mode in-process over each recording's joint states and scores it against the
recording's ground truth (see :mod:`graspstate.common.evaluation`). Human output: one table per
recording in the shape of the paper's Table I; ``--json``: one object
``{"recordings": [{"recording", "scenario", "results": [{"mode", "terminal_pos_err_mm",
"terminal_rot_err_deg", "rms_pos_err_mm", "rms_rot_err_deg", "steps", "wall_s",
"terminal_tilt_err_deg", "rms_tilt_err_deg", "terminal_pos_err_axial_mm",
"terminal_pos_err_radial_mm", "initial_pos_err_mm", "initial_rot_err_deg", "mean_nees",
"coverage_95", "feature_sets", "features_gated"}]}]}`` (tilt, axial, radial: errors about and
along the object's z_O axis removed or split off; feature sets fused and features gated: the
camera modes; NEES of the 6-D pose covariance: see :mod:`graspstate.common.evaluation`).
``--monte-carlo N [--mc-seed S] [--jobs J]``: N initial estimates per recording drawn from its
stated initial covariance, every mode on each, statistics per mode instead of one run (see
:mod:`graspstate.common.monte_carlo`); ``--json`` results then carry ``mc_runs``,
``median_pos_err_mm``, ``p95_pos_err_mm``, ``median_rot_err_deg``, ``p95_rot_err_deg``,
``rms_*``, ``converged_share``, ``diverged``, ``diverged_tilt``, ``mean_nees``, ``nees_band``,
``coverage_95``.
``--plots DIR`` (needs matplotlib, the ``plots`` extra) writes error-over-time figures
(:mod:`graspstate.cli.plots`): with ``--monte-carlo``, ``DIR/<recording stem>_mc.png`` with the
median and the 5-95 % band over the runs per mode; without, ``DIR/<recording stem>_errors.png``
with one line per mode; ``--json`` then also lists them (``"plots"``). The errors over time are
not in the JSON.
``--torque-audit``: no estimation; the torque stage at each ground-truth sample's true state,
counting the torque contacts it accepts on links that do not touch
(:mod:`graspstate.common.torque_audit`; ``--json``: ``{"torque_audit": [...]}``).
``--prediction-audit``: how well the rigid-contact prediction (Eq. 7) follows the true object
motion, with the simulator's contacts, with the model's contacts at the true state, and as the
estimator of the first joint mode in ``--modes`` predicts it
(:mod:`graspstate.common.prediction_audit`; ``--json``: ``{"prediction_audit": [...]}``, the
pooled audit last).
``--record OUT.mcap`` writes every mode's estimates (key ``graspstate/eval/<mode>/estimate``) and
the ground truth; with several recordings, one file each: ``OUT-<recording stem>.mcap``.
``--config FILE``: the ``estimator`` section of a YAML configuration file
(:mod:`graspstate.common.config_file`) replaces the EKF defaults; ``--param`` overrides it.
``--hand URDF|NAME`` and ``--object NAME|DIR`` replace the models the recording's SceneInit
names (e.g. a recording of another robot whose URDF lives elsewhere on this PC).
Several recordings: a progress line per recording on stderr (a bar on a terminal).
Exit status: 0, or 2 for a recording that cannot be read or bad arguments (one line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import yaml

from graspstate.cli import MissingExtraError
from graspstate.common.config_file import ConfigError, load_config
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import (
    DEFAULT_FEATURE_LATENCY_MS,
    DEFAULT_MODES,
    DEFAULT_VISION_LATENCY_MS,
    RecordingResult,
    estimate_key,
    evaluate_recording,
)
from graspstate.common.log import get_logger
from graspstate.common.models.hand import HandModel, resolve_hand_urdf
from graspstate.common.models.objects import ObjectModel
from graspstate.common.monte_carlo import MonteCarloResult, monte_carlo
from graspstate.common.prediction_audit import audit_prediction, format_audits, with_pooled
from graspstate.common.progress import Progress
from graspstate.common.recording import RecordingWriter
from graspstate.common.torque_audit import audit_torque_contacts

log = get_logger("cli.eval")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", type=Path,
                        help="MCAP recordings with ground truth")
    parser.add_argument("--modes", default=",".join(m.value for m in DEFAULT_MODES),
                        help="comma-separated modes (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--record", type=Path, default=None, metavar="OUT.mcap",
                        help="write the estimates and the ground truth to OUT.mcap")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="only the first S seconds of each recording")
    parser.add_argument("--config", type=Path, default=None, metavar="FILE",
                        help="YAML configuration file: its estimator section replaces the EKF "
                             "defaults (graspstate config --dump shows the keys)")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="override an EKF parameter (see graspstate.common.estimation.config)")
    parser.add_argument("--vision-latency-ms", type=float, default=None, metavar="MS",
                        help="camera modes: feature sets reach the estimator this long after "
                        "their image's capture and are fused by rollback (default: the measured "
                        f"path with room for transfer: {DEFAULT_VISION_LATENCY_MS:g} for AprilTag, "
                        f"{DEFAULT_FEATURE_LATENCY_MS:g} for extracted features)")
    parser.add_argument("--hand", default=None, metavar="URDF|NAME",
                        help="hand model instead of the one the recording names")
    parser.add_argument("--object", default=None, metavar="NAME|DIR",
                        help="object model instead of the one the recording names")
    parser.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                        help="N initial estimates drawn from each recording's stated initial "
                             "covariance, every mode on each: statistics instead of one run")
    parser.add_argument("--mc-seed", type=int, default=0, metavar="S",
                        help="seed of the Monte Carlo draws (default: %(default)s)")
    parser.add_argument("--jobs", type=int, default=None, metavar="J",
                        help="worker processes for the Monte Carlo (default: one per core)")
    parser.add_argument("--torque-audit", action="store_true",
                        help="instead of estimating: run the torque stage at the true state and "
                             "count the torque contacts it invents (graspstate.common."
                             "torque_audit)")
    parser.add_argument("--prediction-audit", action="store_true",
                        help="instead of scoring: compare the rigid-contact prediction of the "
                             "object's motion with the true motion (graspstate.common."
                             "prediction_audit)")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR",
                        help="write error-over-time PNGs to DIR (Monte Carlo: median and 5-95 %% "
                             "band per mode; needs matplotlib)")


def parse_modes(text: str) -> tuple[Mode, ...]:
    """Modes from ``rigid,joints``; ``ValueError`` for unknown or not yet available ones."""
    modes = tuple(Mode.parse(t) for t in text.split(",") if t.strip())
    if not modes:
        raise ValueError("--modes is empty")
    return modes


def parse_params(items: list[str], base: EkfConfig | None = None) -> EkfConfig:
    """``base`` (default: the defaults) with ``KEY=VALUE`` overrides (values parsed as YAML
    scalars)."""
    values: dict[str, object] = {} if base is None else {
        f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--param {item!r}: expected KEY=VALUE")
        values[key.strip()] = yaml.safe_load(value)
    return EkfConfig.from_mapping(values)


def _models(args: argparse.Namespace, path: Path) -> tuple[HandModel, ObjectModel] | None:
    """The ``--hand`` / ``--object`` replacements (the other from the recording), or None."""
    if args.hand is None and args.object is None:
        return None
    from graspstate.common.evaluation import load_models
    from graspstate.common.recording import read_scene_init

    scene = read_scene_init(path)
    hand, obj = load_models(scene)
    if args.hand is not None:
        hand = HandModel.from_urdf(resolve_hand_urdf(args.hand, files_first=True))
        missing = sorted(set(scene.joint_names) - set(hand.joint_names))
        if missing:  # the estimator would refuse every joint state
            raise ValueError(f"--hand {args.hand}: the recording's joints {missing} are not "
                             f"the hand's ({', '.join(hand.joint_names)})")
    if args.object is not None:
        obj = ObjectModel.load(args.object)
    return hand, obj


def _record_path(out: Path, recording: Path, several: bool) -> Path:
    return out.with_name(f"{out.stem}-{recording.stem}{out.suffix}") if several else out


def _evaluate(path: Path, modes: tuple[Mode, ...], config: EkfConfig, args: argparse.Namespace,
              several: bool) -> RecordingResult:
    models = _models(args, path)
    if args.record is None:
        return evaluate_recording(path, modes, config, duration_s=args.duration, models=models,
                                  vision_latency_ms=args.vision_latency_ms,
                                  features=args.features)
    with RecordingWriter(_record_path(args.record, path, several)) as writer:
        return evaluate_recording(
            path, modes, config, duration_s=args.duration, models=models,
            vision_latency_ms=args.vision_latency_ms, features=args.features,
            sink=lambda mode, est: writer.write(estimate_key(mode), est),
            truth_sink=writer.write)


def format_table(res: RecordingResult) -> str:
    """One recording's scores in the shape of the paper's Table I (modes as columns)."""
    names = [r.mode for r in res.results]
    width = max(14, *(len(n) + 2 for n in names))
    head = f"{'':<24}" + "".join(f"{n:>{width}}" for n in names)
    rows = [
        ("Position in [mm]", "terminal_pos_err_mm", "{:.1f}"),
        ("Orientation in [deg]", "terminal_rot_err_deg", "{:.1f}"),
        ("RMS position [mm]", "rms_pos_err_mm", "{:.1f}"),
        ("RMS orientation [deg]", "rms_rot_err_deg", "{:.1f}"),
        ("Tilt of z_O [deg]", "terminal_tilt_err_deg", "{:.1f}"),
        ("RMS tilt of z_O [deg]", "rms_tilt_err_deg", "{:.1f}"),
        ("Position along z_O [mm]", "terminal_pos_err_axial_mm", "{:.1f}"),
        ("Position across z_O [mm]", "terminal_pos_err_radial_mm", "{:.1f}"),
        ("steps", "steps", "{:d}"),
        ("wall [s]", "wall_s", "{:.2f}"),
    ]
    lines = [f"{Path(res.recording).name}: scenario {res.scenario}, {res.duration_s:.1f} s", head]
    for label, attr, fmt in rows:
        lines.append(f"{label:<24}" + "".join(
            f"{fmt.format(getattr(r, attr)):>{width}}" for r in res.results))
    if any(Mode.parse(r.mode).uses_vision for r in res.results):
        lines.append(f"{'feature sets fused':<24}" + "".join(
            f"{r.feature_sets:>{width}}" for r in res.results))
    speed = [res.duration_s / r.wall_s if r.wall_s > 0 else float("inf") for r in res.results]
    lines.append(f"{'x real time':<24}" + "".join(f"{s:>{width}.0f}" for s in speed))
    return "\n".join(lines)


def format_mc_table(res: MonteCarloResult) -> str:
    """One recording's Monte Carlo statistics, one row per mode."""
    s0 = res.summaries[0]
    lo, hi = s0.nees_band
    lines = [f"{Path(res.recording).name}: scenario {res.scenario}, {res.duration_s:.1f} s, "
             f"{s0.mc_runs} runs (NEES 95 % band for {s0.mc_runs} runs: {lo:.2f}..{hi:.2f})",
             f"{'mode':<15}{'pos med':>8}{'p95':>7}{'rot med':>8}{'p95':>7}{'tilt':>6}"
             f"{'RMS mm':>8}{'RMS deg':>8}{'closer':>7}{'div':>4}{'divT':>5}{'NEES':>8}"
             f"{'cov95':>6}"]
    for s in res.summaries:
        lines.append(f"{s.mode:<15}{s.median_pos_err_mm:>8.1f}{s.p95_pos_err_mm:>7.1f}"
                     f"{s.median_rot_err_deg:>8.1f}{s.p95_rot_err_deg:>7.1f}"
                     f"{s.median_tilt_err_deg:>6.1f}{s.rms_pos_err_mm:>8.1f}"
                     f"{s.rms_rot_err_deg:>8.1f}{s.converged_share:>7.2f}{s.diverged:>4d}"
                     f"{s.diverged_tilt:>5d}{s.mean_nees:>8.1f}{s.coverage_95:>6.2f}")
    lines.append("(terminal errors in mm and deg: median and 95th percentile over the runs; "
                 "closer: share of runs ending closer than they started; div: diverged runs; "
                 "divT: the same with the tilt of z_O for the rotation)")
    return "\n".join(lines)


def _run_monte_carlo(args: argparse.Namespace, modes: tuple[Mode, ...],
                     config: EkfConfig) -> int:
    if args.record is not None:
        print("graspstate eval: --record and --monte-carlo do not go together", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        results = monte_carlo(args.recordings, modes, args.monte_carlo, seed=args.mc_seed,
                              config=config, duration_s=args.duration, jobs=args.jobs,
                              vision_latency_ms=args.vision_latency_ms, features=args.features)
    except (ValueError, OSError) as exc:
        print(f"graspstate eval: {exc}".replace("\n", " "), file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    plots = _write_plots(args.plots, results) if args.plots is not None else []
    if args.json:
        report = {"recordings": [r.to_json() for r in results], "mc_seed": args.mc_seed,
                  "wall_s": round(wall, 2)}
        print(json.dumps(report | ({"plots": plots} if args.plots is not None else {})))
    else:
        print("\n\n".join(format_mc_table(r) for r in results))
        print(f"\nMonte Carlo: {len(results)} recordings x {args.monte_carlo} runs in "
              f"{wall:.1f} s")
        for plot in plots:
            print(f"plot: {plot}")
    return 0


def _run_torque_audit(args: argparse.Namespace, config: EkfConfig) -> int:
    audits = []
    for path in args.recordings:
        try:
            audits.append(audit_torque_contacts(path, config))
        except (ValueError, OSError) as exc:
            text = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
            print(f"graspstate eval: {text}".replace("\n", " "), file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps({"torque_audit": [a.to_json() for a in audits]}))
        return 0
    print(f"{'recording':<28}{'samples':>8}{'gap seen':>9}{'accepted':>9}{'false':>7}"
          f"{'false/sample':>13}")
    for a in audits:
        print(f"{Path(a.recording).name:<28}{a.samples:>8d}{a.gap_candidates:>9d}"
              f"{a.accepted_gap:>9d}{a.false_accepted:>7d}{a.false_per_sample:>13.3f}")
    print("(torque stage at the true state; accepted: candidates with a gap it accepts; false: "
          "of those, links the simulator does not report touching)")
    return 0


def _run_prediction_audit(args: argparse.Namespace, modes: tuple[Mode, ...],
                          config: EkfConfig) -> int:
    joint_modes = [m for m in modes if m in (Mode.JOINTS, Mode.JOINTS_TORQUE)]
    if not joint_modes:
        print("graspstate eval: --prediction-audit needs joints or joints+torque in --modes",
              file=sys.stderr)
        return 2
    audits = []
    for path in args.recordings:
        try:
            audits.append(audit_prediction(path, config, joint_modes[0]))
        except (ValueError, OSError) as exc:
            text = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
            print(f"graspstate eval: {text}".replace("\n", " "), file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps({"prediction_audit": [a.to_json() for a in with_pooled(audits)]}))
        return 0
    print("\n".join(format_audits(audits)))
    return 0


def _write_plots(folder: Path, results: list[MonteCarloResult] | list[RecordingResult],
                 ) -> list[str]:
    """One PNG per recording in ``folder`` (see :mod:`graspstate.cli.plots`); their paths."""
    from graspstate.cli import plots

    return [str(plots.save_mc_plot(r, folder) if isinstance(r, MonteCarloResult)
                else plots.save_run_plot(r, folder)) for r in results]


def run(args: argparse.Namespace) -> int:
    try:
        modes = parse_modes(args.modes)
        loaded = load_config(args.config) if args.config is not None else None
        config = parse_params(args.param, None if loaded is None else loaded.estimator)
        args.features = None if loaded is None else loaded.features
        if args.monte_carlo is not None and (args.hand or args.object):
            raise ValueError("--hand and --object do not go with --monte-carlo yet")
        if args.monte_carlo is not None and args.monte_carlo < 1:
            raise ValueError(f"--monte-carlo {args.monte_carlo}: expected N >= 1")
        if args.jobs is not None and args.jobs < 1:
            raise ValueError(f"--jobs {args.jobs}: expected J >= 1")
        if args.plots is not None:
            from graspstate.cli.plots import require_matplotlib

            require_matplotlib()  # before the runs, not after them
            if args.plots.exists() and not args.plots.is_dir():
                raise ValueError(f"--plots {args.plots}: not a directory")
    except ConfigError as exc:
        print(f"graspstate eval: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"graspstate eval: {exc}", file=sys.stderr)
        return 2
    except MissingExtraError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.torque_audit:
        return _run_torque_audit(args, config)
    if args.prediction_audit:
        return _run_prediction_audit(args, modes, config)
    if args.monte_carlo is not None:
        return _run_monte_carlo(args, modes, config)
    several = len(args.recordings) > 1
    results = []
    with Progress("eval", total=len(args.recordings), enabled=several) as bar:
        for path in args.recordings:
            try:
                results.append(_evaluate(path, modes, config, args, several))
            except (ValueError, OSError) as exc:  # RecordingError, MessageError, model files
                log.debug("evaluating %s failed", path, exc_info=True)
                text = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
                print(f"graspstate eval: {text}".replace("\n", " "), file=sys.stderr)
                return 2
            bar.advance(detail=path.name)
    plots = _write_plots(args.plots, results) if args.plots is not None else []
    if args.json:
        report = {"recordings": [r.to_json() for r in results]}
        print(json.dumps(report | ({"plots": plots} if args.plots is not None else {})))
    else:
        print("\n\n".join(format_table(r) for r in results))
        for plot in plots:
            print(f"plot: {plot}")
    return 0
