"""``graspstate export R.mcap... --foxglove OUT.mcap [--modes ...] [--estimates E.mcap]...``.

Writes a recording and its estimates as an MCAP that Foxglove opens: the channels of the live
``graspstate service foxglove`` (the same :class:`graspstate.services.foxglove.core.Bridge`),
each with the Foxglove SDK's own protobuf schema (``foxglove.FrameTransforms``,
``foxglove.SceneUpdate``, ``foxglove.CompressedImage``, ...; ``docs/foxglove/README.md`` lists
them), log time = the message's ``stamp_ns``. The msgpack channels themselves are not copied.

Estimates, per recording: its own estimate channels (``NS/eval/<mode>/estimate`` as
``graspstate eval --record`` writes them, or ``NS/fusion/estimate``) if it has any; else
those of ``--estimates E.mcap`` (an ``eval --record`` output; the flag once per recording, in
the same order); else the in-process evaluation runs first (``--modes``, ``--param``,
``--duration``, as ``graspstate eval``). Ground truth (``truth/NS/...``) is exported when the
recording has it (translucent object, errors, NEES). With several recordings, one file each:
``OUT-<recording stem>.mcap``. ``--duration S`` keeps the first S seconds of joint states
(estimates and every other channel).

Progress on stderr (one bar on a terminal, plain lines otherwise); one line per written file on
stdout. Exit status: 0, or 2 for a recording that cannot be read, an output that cannot be
written or bad arguments (one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import foxglove

from graspstate.cli.eval import parse_modes, parse_params
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import DEFAULT_MODES
from graspstate.common.log import get_logger
from graspstate.common.progress import Progress
from graspstate.common.recording import RecordingReader
from graspstate.services.foxglove import offline
from graspstate.services.foxglove.core import Bridge, ChannelSet, TagDetector

log = get_logger("cli.export")
STEPS = 10  # progress steps per recording: 2 for the evaluation, the rest for writing


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", type=Path, help="MCAP recordings")
    parser.add_argument("--foxglove", type=Path, required=True, metavar="OUT.mcap",
                        help="the MCAP to write (replaced if it exists); several recordings: "
                             "OUT-<recording stem>.mcap each")
    parser.add_argument("--modes", default=",".join(m.value for m in DEFAULT_MODES),
                        help="modes to evaluate when a recording has no estimates "
                             "(default: %(default)s)")
    parser.add_argument("--estimates", type=Path, action="append", default=None,
                        metavar="E.mcap",
                        help="estimates from `graspstate eval --record`; repeat once per "
                             "recording, in the same order")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="only the first S seconds of each recording")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="override an EKF parameter of the evaluation")
    parser.add_argument("--no-tags", action="store_true",
                        help="do not detect AprilTags for the image overlay (faster)")


def output_path(out: Path, recording: Path, several: bool) -> Path:
    """``OUT.mcap``, or ``OUT-<recording stem>.mcap`` for one of several recordings."""
    return out.with_name(f"{out.stem}-{recording.stem}{out.suffix}") if several else out


def export_recording(path: Path, out: Path, *, modes: tuple[Mode, ...], config: EkfConfig,
                     duration_s: float | None = None, estimates_path: Path | None = None,
                     tag_detector: TagDetector | None = None,
                     bar: Progress | None = None) -> Counter[str]:
    """Write ``path`` and its estimates to ``out`` through the Bridge; the messages per topic.

    Raises RecordingError (a ValueError) for unreadable recordings, OSError for ``out``."""
    reader = RecordingReader(path)
    end = offline.end_ns(reader, duration_s)
    own = offline.estimate_keys(reader)
    if own:
        estimates: offline.Estimates = []  # they come with the recording's messages
    elif estimates_path is not None:
        estimates = offline.read_estimates(estimates_path, end)
    else:
        estimates = offline.run_estimates(path, modes, config, duration_s)
    if bar is not None:
        bar.advance(2, detail=f"{path.name}: estimates")
    counts = len(estimates) + sum(c.count for c in reader.channels())
    span = reader.span_ns()
    if end is not None and span is not None and span[1] > span[0]:  # the share before the cut
        counts = len(estimates) + round((counts - len(estimates))
                                        * min(1.0, (end - span[0]) / (span[1] - span[0])))
    context = foxglove.Context()
    writer = foxglove.open_mcap(out, allow_overwrite=True, context=context)
    channels = ChannelSet(context)
    bridge = Bridge(tag_detector=tag_detector)
    per_topic: Counter[str] = Counter()
    step = max(1, counts // (STEPS - 2))
    shown = 2
    try:
        for i, item in enumerate(offline.merged(path, estimates, end)):
            outputs = bridge.on_message(item.key, item.message)
            channels.log(outputs, item.stamp_ns)
            per_topic.update(topic for topic, _ in outputs)
            if bar is not None and (i + 1) % step == 0 and shown < STEPS - 1:
                bar.advance(detail=path.name)
                shown += 1
    finally:
        channels.close()
        writer.close()
    if bar is not None:
        bar.advance(STEPS - shown, detail=f"{path.name} -> {out.name}")
    return per_topic


def run(args: argparse.Namespace) -> int:
    try:
        modes = parse_modes(args.modes)
        config = parse_params(args.param)
        if args.duration is not None and args.duration <= 0:
            raise ValueError(f"--duration {args.duration}: expected S > 0")
        if args.estimates is not None and len(args.estimates) != len(args.recordings):
            raise ValueError(f"--estimates: {len(args.estimates)} files for "
                             f"{len(args.recordings)} recordings")
        if not args.foxglove.parent.is_dir():
            raise ValueError(f"--foxglove {args.foxglove}: no folder {args.foxglove.parent}")
    except ValueError as exc:
        print(f"graspstate export: {exc}", file=sys.stderr)
        return 2
    detector = None
    if not args.no_tags:
        from graspstate.services.foxglove.camera import make_tag_detector

        detector = make_tag_detector()
    several = len(args.recordings) > 1
    written: list[tuple[Path, Counter[str]]] = []
    with Progress("export", total=STEPS * len(args.recordings)) as bar:
        for i, path in enumerate(args.recordings):
            out = output_path(args.foxglove, path, several)
            try:
                counts = export_recording(
                    path, out, modes=modes, config=config, duration_s=args.duration,
                    estimates_path=args.estimates[i] if args.estimates else None,
                    tag_detector=detector, bar=bar)
            except (ValueError, OSError, RuntimeError) as exc:  # RuntimeError: the SDK's writer
                log.debug("exporting %s failed", path, exc_info=True)
                text = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
                print(f"graspstate export: {text}".replace("\n", " "), file=sys.stderr)
                return 2
            written.append((out, counts))
    for out, counts in written:
        print(f"{out}: {sum(counts.values())} messages on {len(counts)} Foxglove channels")
    return 0
