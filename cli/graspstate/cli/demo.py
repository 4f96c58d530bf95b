"""``graspstate demo [--recording R] [--json] [--out DIR] [--launch FILE] [--port N]
[--foxglove] [--in-process] [--compare]``: the main job.

It launches the pipeline of ``launch/demo.yaml`` (every stage its own process over Zenoh on
loopback: kinematics, torque, a fusion per mode, vision for the AprilTags;
:mod:`graspstate.cli.launch`), plays each shipped recording (or the ones given) through it, paced
by the pipeline's progress so that nothing is dropped (:mod:`graspstate.cli.demo_pipeline`),
records what fusion published to ``OUT/<stem>-pipeline.mcap``, prints the error table in the
shape of the paper's Table I and writes a report (``report.md``, one error plot per recording
when matplotlib, the ``plots`` extra, is installed, and a camera frame with the estimates'
outlines) to ``--out``. ``--json`` prints one object: the recordings' results and a
``pipeline`` object (each node: service, pid, host, messages in and out, latency median and p99,
restarts, CPU share during the demo). The launch file's ``foxglove`` node stays off unless
``--foxglove`` (then the replay can be watched in Foxglove on ws://127.0.0.1:8765).

``--in-process`` runs the same modes in this process instead (``graspstate eval``'s path);
``--compare`` runs both and reports the largest difference of each mode's terminal errors.
The shipped recordings are looked for in ``--recordings``, else ``$GRASPSTATE_RECORDINGS``, else
``./recordings``; the launch file is ``--launch``, else ``./launch/demo.yaml``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import RecordingResult, evaluate_recording
from graspstate.common.log import get_logger
from graspstate.common.messages import MessageError
from graspstate.common.progress import Progress
from graspstate.common.recording import RecordingError, RecordingReader
from graspstate.common.resources import recordings_dir

log = get_logger("demo")

SHIPPED = ("ketchup", "brush", "water", "shampoo", "pen")
DEFAULT_LAUNCH = Path("launch/demo.yaml")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recording", type=Path, action="append", default=None,
                        help="recording to run (repeatable; default: every shipped recording)")
    parser.add_argument("--recordings", type=Path, default=None,
                        help="folder of the shipped recordings (default: $GRASPSTATE_RECORDINGS,"
                             " else ./recordings)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="report folder (default: %(default)s)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--launch", type=Path, default=DEFAULT_LAUNCH,
                        help="launch file of the pipeline (default: %(default)s)")
    parser.add_argument("--port", type=int, default=None,
                        help="the router's port on 127.0.0.1 (default: the launch file's)")
    parser.add_argument("--foxglove", action="store_true",
                        help="keep the launch file's foxglove node on (ws://127.0.0.1:8765): "
                             "watch the replay in Foxglove")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--in-process", action="store_true",
                       help="run the modes in this process (no pipeline)")
    group.add_argument("--compare", action="store_true",
                       help="run the pipeline and the in-process path; report the differences")


def _shipped(folder: Path) -> list[Path]:
    return [p for p in (folder / f"{n}.mcap" for n in SHIPPED) if p.exists()]


def _camera_frame(path: Path, out: Path, estimates: Path | None = None) -> Path | None:
    """The recording's camera frame at 10 s with the detected tag corners and the projected
    outlines of each mode's estimate and of the truth (``OUT/<stem>_frame.png``), or None
    (logged) without the foxglove and vision extras or without an image by then."""
    if importlib.util.find_spec("foxglove") is None or importlib.util.find_spec("cv2") is None:
        log.warning("no camera frame in the report: needs the foxglove and vision extras")
        return None
    from graspstate.services.foxglove.snapshot import snapshot

    try:
        png, _ = snapshot(path, estimates_file=estimates)
    except ValueError as exc:
        log.warning("no camera frame for %s: %s", path.name, exc)
        return None
    frame = out / f"{path.stem}_frame.png"
    frame.write_bytes(png)
    return frame


def _fail(text: str) -> int:
    print(f"graspstate demo: {text}".replace("\n", " "), file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    folder = recordings_dir(args.recordings)
    paths = args.recording or _shipped(folder)
    if not paths:
        return _fail(f"no shipped recordings in {folder.resolve()} (pass --recordings DIR or set "
                     "GRASPSTATE_RECORDINGS; make recordings writes them)")
    for path in paths:  # unreadable recordings fail now, before any process starts
        try:
            RecordingReader(path).channels()
        except (RecordingError, OSError) as exc:
            return _fail(str(exc))
    args.out.mkdir(parents=True, exist_ok=True)
    figures = _FigureWorker(args.out, pipeline=not args.in_process)
    try:
        return _run(args, paths, figures)
    finally:
        figures.close()


def _run(args: argparse.Namespace, paths: list[Path], figures: _FigureWorker) -> int:
    pipeline: dict[str, Any] | None = None
    in_process: list[RecordingResult] | None = None
    try:
        if args.in_process:
            from graspstate.cli.demo_pipeline import fusion_modes
            from graspstate.common.launch_graph import LaunchError, load_graph

            try:
                modes = [Mode.parse(m) for m in fusion_modes(load_graph(args.launch))]
            except LaunchError as exc:
                return _fail(str(exc))
            results = _in_process(paths, modes, on_result=figures.submit)
        else:
            from graspstate.cli.demo_pipeline import PipelineError, run_pipeline

            try:
                results, pipeline = run_pipeline(
                    args.launch, paths, args.out, port=args.port, on_result=figures.submit,
                    disable=() if args.foxglove else ("foxglove",))
            except PipelineError as exc:
                print(f"graspstate demo: {exc}", file=sys.stderr)
                return 1
            if args.compare:
                in_process = _in_process(paths, [Mode.parse(r.mode) for r in results[0].results])
    except (RecordingError, MessageError, OSError, ValueError) as exc:
        return _fail(str(exc))
    report = _report(results, args.out, pipeline, quiet=args.json, figures=figures)
    comparison = None if in_process is None else _compare(results, in_process)
    if args.json:
        out: dict[str, Any] = {"recordings": [r.to_json() for r in results],
                               "report": str(report)}
        if pipeline is not None:
            out["pipeline"] = pipeline
        if comparison is not None:
            out["comparison"] = comparison
        print(json.dumps(out))
    else:
        if pipeline is not None:
            print(f"pipeline: {len(pipeline['nodes'])} processes, {pipeline['wall_s']:.1f} s")
        if comparison is not None:
            for mode, d in comparison["max_abs_diff"].items():
                print(f"pipeline vs in-process, {mode}: terminal position {d['pos_mm']:.2g} mm, "
                      f"orientation {d['rot_deg']:.2g} deg (largest over the recordings)")
        print(f"report: {report}")
    return 0


def _in_process(paths: list[Path], modes: list[Mode],
                on_result: Callable[[RecordingResult], None] | None = None,
                ) -> list[RecordingResult]:
    out = []
    with Progress("in-process eval", total=len(paths)) as bar:
        for path in paths:
            out.append(evaluate_recording(path, modes))
            if on_result is not None:
                on_result(out[-1])
            bar.advance(detail=path.name)
    return out


def _compare(pipeline: list[RecordingResult], in_process: list[RecordingResult],
             ) -> dict[str, Any]:
    """The largest |difference| per mode of the terminal errors, and per recording."""
    worst: dict[str, dict[str, float]] = {}
    rows = []
    for a, b in zip(pipeline, in_process, strict=True):
        theirs = {r.mode: r for r in b.results}
        for r in a.results:
            o = theirs[r.mode]
            d = {"pos_mm": abs(r.terminal_pos_err_mm - o.terminal_pos_err_mm),
                 "rot_deg": abs(r.terminal_rot_err_deg - o.terminal_rot_err_deg),
                 "rms_pos_mm": abs(r.rms_pos_err_mm - o.rms_pos_err_mm),
                 "feature_sets": float(abs(r.feature_sets - o.feature_sets))}
            rows.append({"recording": a.recording, "mode": r.mode, **d})
            w = worst.setdefault(r.mode, dict.fromkeys(d, 0.0))
            for k, v in d.items():
                w[k] = max(w[k], v)
    return {"max_abs_diff": worst, "rows": rows}


def _figures(result: RecordingResult, out: Path, published: Path | None) -> list[str]:
    """The report lines of one recording's pictures: its error plot (with matplotlib) and its
    camera frame (with the estimates of ``published``, else run in-process). Runs in a worker
    process while the pipeline plays the next recording."""
    lines: list[str] = []
    if importlib.util.find_spec("matplotlib") is not None:
        from graspstate.cli.plots import save_run_plot

        plot = save_run_plot(result, out, title=f"{result.scenario}: estimate vs ground truth")
        lines += [f"![errors]({plot.name})", ""]
    frame = _camera_frame(Path(result.recording), out, published)
    if frame is not None:
        lines += [f"![camera frame with the tag corners and the outlines of the estimates "
                  f"and of the truth]({frame.name})", ""]
    return lines


class _FigureWorker:
    """One process making the pictures of each recording as soon as its results exist (it
    uses the core the pipeline leaves idle); ``lines(i)`` waits for recording i's."""

    def __init__(self, out: Path, pipeline: bool) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.out, self.pipeline = out, pipeline
        # spawn, not fork: this process holds Zenoh's threads
        self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._futures: list[Any] = []

    def submit(self, result: RecordingResult) -> None:
        published = self.out / f"{Path(result.recording).stem}-pipeline.mcap"
        use = published if self.pipeline and published.exists() else None
        self._futures.append(self._pool.submit(_figures, result, self.out, use))

    def lines(self, i: int) -> list[str]:
        return list(self._futures[i].result())

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _report(results: list[RecordingResult], out: Path, pipeline: dict[str, Any] | None,
            quiet: bool, figures: _FigureWorker) -> Path:
    from graspstate.cli.eval import format_table

    if importlib.util.find_spec("matplotlib") is None:
        log.warning("matplotlib is not installed (the plots extra): the report has no plots")
    lines = ["# graspstate demo report", ""]
    if pipeline is not None:
        lines += ["Run through the pipeline: every stage its own process over Zenoh "
                  f"({pipeline['launch']}). Latency: receipt to output during the paced replay "
                  "(queueing included), the median of the per-second medians and the largest "
                  "per-second p99.", "",
                  "| node | service | pid | in | out | latency median / p99 (ms) | CPU share |",
                  "|---|---|---|---|---|---|---|"]
        for n in pipeline["nodes"]:
            lines.append(f"| {n['id']} | {n['service']} | {n['pid']} | {n['received']} | "
                         f"{n['sent']} | {n['latency_median_ms']:.2f} / "
                         f"{n['latency_p99_ms']:.2f} | {_share(n['cpu_share'])} |")
        lines.append("")
    for i, result in enumerate(results):
        table = format_table(result)
        if not quiet:
            print(table + "\n", flush=True)
        lines += [f"## {result.scenario}", "", "```", table, "```", "", *figures.lines(i)]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def _share(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"

