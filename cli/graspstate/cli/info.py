"""``graspstate info R.mcap [--json]``: channels, counts, rates and time span of a recording.

Text output: one line per channel (key, type, count, mean rate, first and last stamp in seconds of
the robot's clock) and the span. ``--json`` prints one object::

    {"path", "duration_s", "complete", "channels": [{"key", "type", "count", "rate_hz",
                                                     "first_ns", "last_ns"}]}

``complete`` is false for a recording that lost its summary (a killed recorder): it was read up
to its last complete chunk. A missing or unreadable file prints one line to stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from graspstate.common.log import get_logger
from graspstate.common.recording import ChannelInfo, RecordingError, RecordingReader


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, metavar="R.mcap", help="MCAP recording")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def summary(path: Path) -> dict[str, Any]:
    """The ``--json`` object of ``path``; raises RecordingError."""
    reader = RecordingReader(path)
    chans = reader.channels()
    span = reader.span_ns()
    return {
        "path": str(path),
        "duration_s": (span[1] - span[0]) * 1e-9 if span else 0.0,
        "complete": reader.complete,
        "channels": [{"key": c.key, "type": c.type_name, "count": c.count,
                      "rate_hz": c.rate_hz, "first_ns": c.first_ns, "last_ns": c.last_ns}
                     for c in chans],
    }


def _table(path: Path, chans: list[ChannelInfo], info: dict[str, Any]) -> str:
    head = ("key", "type", "count", "rate_Hz", "first_s", "last_s")
    rows = [(c.key, c.type_name or "-", str(c.count), f"{c.rate_hz:.1f}",
             f"{c.first_ns * 1e-9:.6f}", f"{c.last_ns * 1e-9:.6f}") for c in chans]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    lines = [f"{path}: {len(chans)} channels, {sum(c.count for c in chans)} messages, "
             f"{info['duration_s']:.3f} s"]
    if not info["complete"]:
        lines.append("  incomplete: no summary (recorder killed?); read up to the last "
                     "complete chunk")
    for r in [head, *rows]:
        # text columns left-aligned, numbers right-aligned
        cells = [r[i].ljust(widths[i]) if i < 2 else r[i].rjust(widths[i]) for i in range(len(r))]
        lines.append("  " + "  ".join(cells).rstrip())
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    path: Path = args.recording
    # The output says whether the file is complete; the reader's warnings would only repeat it,
    # and an error must stay one line: they show with -v only.
    log = get_logger("recording")
    level = log.level
    if not getattr(args, "verbose", 0):
        log.setLevel(logging.ERROR)
    try:
        info = summary(path)
    except RecordingError as exc:
        print(f"graspstate info: error: {exc}", file=sys.stderr)
        return 2
    finally:
        log.setLevel(level)
    if args.json:
        print(json.dumps(info))
    else:
        chans = [ChannelInfo(c["key"], c["type"], c["count"], c["first_ns"], c["last_ns"])
                 for c in info["channels"]]
        print(_table(path, chans, info))
    return 0
