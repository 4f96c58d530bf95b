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

from graspstate.common.evaluation import DEFAULT_MODES, RecordingResult, evaluate_recording
from graspstate.common.log import get_logger
from graspstate.common.messages import MessageError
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


def _camera_frame(path: Path, out: Path) -> Path | None:
    """The recording's camera frame at 10 s with the detected tag corners and the projected
    outlines of each mode's estimate and of the truth (``OUT/<stem>_frame.png``), or None
    (logged) without the foxglove and vision extras or without an image by then."""
    if importlib.util.find_spec("foxglove") is None or importlib.util.find_spec("cv2") is None:
        log.warning("no camera frame in the report: needs the foxglove and vision extras")
        return None
    from graspstate.services.foxglove.snapshot import snapshot

    try:
        png, _ = snapshot(path)
    except ValueError as exc:
        log.warning("no camera frame for %s: %s", path.name, exc)
        return None
    frame = out / f"{path.stem}_frame.png"
    frame.write_bytes(png)
    return frame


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
            result = evaluate_recording(path, DEFAULT_MODES)
        except (RecordingError, MessageError, OSError) as exc:
            print(f"graspstate demo: {exc}".replace("\n", " "), file=sys.stderr)
            return 2
        results.append(result)
        table = format_table(result)
        if not args.json:
            print(table + "\n", flush=True)
        lines += [f"## {result.scenario}", "", "```", table, "```", ""]
        if plots:
            from graspstate.cli.plots import save_run_plot

            plot = save_run_plot(result, args.out,
                                 title=f"{result.scenario}: estimate vs ground truth")
            lines += [f"![errors]({plot.name})", ""]
        frame = _camera_frame(path, args.out)
        if frame is not None:
            lines += [f"![camera frame with the tag corners and the outlines of the estimates "
                      f"and of the truth]({frame.name})", ""]
    report = args.out / "report.md"
    report.write_text("\n".join(lines))
    if args.json:
        print(json.dumps({"recordings": [r.to_json() for r in results], "report": str(report)}))
    else:
        print(f"report: {report}")
    return 0
