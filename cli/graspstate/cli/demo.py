"""``graspstate demo [--recording R] [--recordings DIR] [--json] [--out DIR]``: the main job.

Today it runs the estimator in-process (``joints``, ``joints+torque``) and the ``rigid`` baseline
over each shipped recording (or the ones given), prints the error table in the shape of the
paper's Table I, and writes a report (``report.md``, and one error plot per recording when
matplotlib, the ``plots`` extra, is installed) to ``--out``. The shipped recordings are looked
for in ``--recordings``, else ``$GRASPSTATE_RECORDINGS``, else ``./recordings``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

from graspstate.common import frames as fr
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import (
    DEFAULT_MODES,
    RecordingResult,
    Track,
    evaluate_recording,
    nearest_indices,
)
from graspstate.common.log import get_logger
from graspstate.common.messages import GraspEstimate, GroundTruth, MessageError
from graspstate.common.recording import RecordingError
from graspstate.common.resources import recordings_dir

log = get_logger("demo")

SHIPPED = ("ketchup", "brush", "water", "shampoo", "pen")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recording", type=Path, action="append", default=None,
                        help="recording to run (repeatable; default: every shipped recording)")
    parser.add_argument("--recordings", type=Path, default=None,
                        help="folder of the shipped recordings (default: $GRASPSTATE_RECORDINGS,"
                             " else ./recordings)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="report folder (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _shipped(folder: Path) -> list[Path]:
    return [p for p in (folder / f"{n}.mcap" for n in SHIPPED) if p.exists()]


def _run_one(path: Path) -> tuple[RecordingResult, dict[Mode, Track], Track]:
    tracks = {m: Track() for m in DEFAULT_MODES}
    truth = Track()

    def on_estimate(mode: Mode, est: GraspEstimate) -> None:
        tracks[mode].append(est.stamp_ns, est.X_PO.matrix())

    def on_truth(_key: str, gt: GroundTruth) -> None:
        truth.append(gt.stamp_ns, gt.X_PO.matrix())

    result = evaluate_recording(path, DEFAULT_MODES, sink=on_estimate, truth_sink=on_truth)
    return result, tracks, truth


def _plot(path: Path, result: RecordingResult, tracks: dict[Mode, Track], truth: Track) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_p, ax_r) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    t0 = truth.stamps_ns[0]
    for mode, track in tracks.items():
        if len(track) == 0:
            continue
        idx = nearest_indices(track.stamps_ns, truth.stamps_ns)
        err = np.array([fr.pose_error(Xt, Xe)
                        for Xt, Xe in zip(truth.poses, track.poses[idx], strict=True)])
        t = (truth.stamps_ns - t0) * 1e-9
        ax_p.plot(t, err[:, 0] * 1e3, label=mode.value)
        ax_r.plot(t, np.degrees(err[:, 1]), label=mode.value)
    ax_p.set_ylabel("position error [mm]")
    ax_r.set_ylabel("orientation error [deg]")
    ax_r.set_xlabel("time [s]")
    ax_p.set_title(f"{result.scenario}: estimate vs ground truth")
    ax_p.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from graspstate.cli.eval import format_table

    folder = recordings_dir(args.recordings)
    paths = args.recording or _shipped(folder)
    if not paths:
        print(f"graspstate demo: no shipped recordings in {folder.resolve()} (pass --recordings "
              "DIR or set GRASPSTATE_RECORDINGS; make recordings writes them)", file=sys.stderr)
        return 2
    plots = importlib.util.find_spec("matplotlib") is not None
    if not plots:
        log.warning("matplotlib is not installed (the plots extra): the report has no plots")
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[RecordingResult] = []
    lines = ["# graspstate demo report", ""]
    for path in paths:
        try:
            result, tracks, truth = _run_one(path)
        except (RecordingError, MessageError, OSError) as exc:
            print(f"graspstate demo: {exc}".replace("\n", " "), file=sys.stderr)
            return 2
        results.append(result)
        table = format_table(result)
        if not args.json:
            print(table + "\n", flush=True)
        lines += [f"## {result.scenario}", "", "```", table, "```", ""]
        if plots:
            plot = args.out / f"{Path(path).stem}_errors.png"
            _plot(plot, result, tracks, truth)
            lines += [f"![errors]({plot.name})", ""]
    report = args.out / "report.md"
    report.write_text("\n".join(lines))
    if args.json:
        print(json.dumps({"recordings": [r.to_json() for r in results], "report": str(report)}))
    else:
        print(f"report: {report}")
    return 0
