"""A camera frame with the Foxglove overlays, as a PNG: what the Image panel shows.

``python -m graspstate.services.foxglove.snapshot R.mcap --out FRAME.png [--time S]`` runs the
in-process evaluation over the first S seconds (default 10) of the recording, feeds the last
message of each of the recording's keys and each mode's last estimate up to S through the same
:class:`~graspstate.services.foxglove.core.Bridge` the service and ``graspstate export`` use
(what is drawn reads only its latest state), and draws on the last camera image at or before S:
the detected AprilTags (corner loop, corner 0 dotted, id), the projected convex outline of the
object at each estimate (its mode's colour) and at the truth (green). The caption gives the
scenario, the time and each mode's position / rotation error against the truth (mm, deg).
``docs/images/foxglove_frame.png`` is made this way from ``recordings/ketchup.mcap``.

Needs OpenCV (``vision`` extra) and Debian's ``libapriltag3`` (without it: no tag corners).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from graspstate.common import frames as fr
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import DEFAULT_MODES
from graspstate.common.log import get_logger, setup_logging
from graspstate.common.messages import GroundTruth, Image, SceneInit
from graspstate.common.recording import RecordingReader
from graspstate.services.foxglove import offline
from graspstate.services.foxglove.camera import make_tag_detector, snapshot_png
from graspstate.services.foxglove.core import Bridge, camera_id

log = get_logger("foxglove.snapshot")


def snapshot(path: Path | str, time_s: float = 10.0,
             modes: tuple[Mode, ...] = DEFAULT_MODES,
             estimates_file: Path | str | None = None) -> tuple[bytes, str]:
    """The annotated PNG of the last image at or before ``time_s`` s (after the first joint
    state) of ``path``, and its caption. The estimates drawn: those recorded in ``path``, else
    those of ``estimates_file`` (e.g. what a pipeline published), else ``modes`` run in-process.
    ValueError if there is no image by then."""
    reader = RecordingReader(path)
    cut = offline.end_ns(reader, time_s)
    if offline.estimate_keys(reader):
        estimates: offline.Estimates = []
    elif estimates_file is not None:
        estimates = offline.read_latest_estimates(estimates_file, cut)
    else:
        estimates = offline.latest_estimates(
            offline.run_estimates(path, modes, duration_s=time_s))
    # What is drawn reads only the Bridge's latest state (each mode's estimate, the truth, the
    # camera, the models): the last message of each key is enough, not the whole stream.
    bridge = Bridge()  # no tag detection on the images before the one drawn
    last: tuple[str, Image] | None = None
    scenario = Path(path).stem
    truth: GroundTruth | None = None
    for item in [*offline.latest_recorded(path, cut),
                 *(offline.Item(e.stamp_ns, k, e) for k, e in estimates)]:
        msg = item.message
        if isinstance(msg, Image):
            last = (item.key, msg)
        elif isinstance(msg, SceneInit):
            scenario = msg.scenario
        elif isinstance(msg, GroundTruth):
            truth = msg
        bridge.on_message(item.key, msg)
    if last is None:
        raise ValueError(f"{path}: no camera image in the first {time_s} s")
    key, img = last
    bridge.tag_detector = make_tag_detector()
    outlines, tags = bridge.overlay(camera_id(key, bridge.namespace), img)
    first_ns = (cut if cut is not None else img.stamp_ns) - round(time_s * 1e9)
    t_s = (img.stamp_ns - first_ns) * 1e-9
    parts = [f"{scenario}  t = {t_s:.1f} s"]
    if truth is not None and bridge.estimates:
        errors = []
        for mode, est in bridge.estimates.items():
            dp, dth = fr.pose_error(truth.X_PO.matrix(), est.X_PO.matrix())
            errors.append(f"{mode} {1e3 * dp:.1f} mm {math.degrees(dth):.1f} deg")
        parts.append("error: " + ", ".join(errors))
    parts.append(f"tags: {len(tags)}")
    caption = "   ".join(parts)
    return snapshot_png(img, outlines, tags, caption), caption


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m graspstate.services.foxglove.snapshot",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("--out", type=Path, required=True, metavar="FRAME.png")
    parser.add_argument("--time", type=float, default=10.0, metavar="S",
                        help="the last image at or before S s (default: %(default)s)")
    args = parser.parse_args(argv)
    setup_logging()
    try:
        png, caption = snapshot(args.recording, args.time)
        args.out.write_bytes(png)
    except (ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    log.info("%s: %s", args.out, caption)
    return 0


if __name__ == "__main__":
    sys.exit(main())
