"""``graspstate bench [--json] [--steps N] [--object NAME] [--recording R.mcap]
[--apriltag-recording R.mcap]``.

Times one fusion step (predict + contacts + update, ``joints+torque``) of the project hand on an
object (default: the shampoo, the most convex pieces) at a grasp-like state, split into its
parts, the offline replay speed of ``joints+torque`` on a shipped recording (or a synthetic
one), and the AprilTag detection per camera image (``--apriltag-recording``, default the shipped
ketchup recording). See :mod:`graspstate.benchmark`. Targets (reported, not enforced):
step p99 <= 1 ms, replay >= 20x real time, AprilTag <= 15 ms per 640x480 image.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from graspstate.common.recording import RecordingError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--steps", type=int, default=2000, help="fusion steps to time")
    parser.add_argument("--object", default="shampoo", help="object model (default: shampoo)")
    parser.add_argument("--hand", type=Path, default=None, help="hand URDF (default: project)")
    parser.add_argument("--recording", type=Path, default=None,
                        help="recording for the replay speed (default: the first shipped one)")
    parser.add_argument("--apriltag-recording", type=Path, default=None,
                        help="recording whose camera images time the AprilTag detector "
                             "(default: the shipped ketchup.mcap)")


def format_report(r: dict[str, Any]) -> str:
    fs = r["fusion_step"]
    lines = [f"fusion step: {r['hand']} ({r['nq']} joints), {r['object']} ({r['pieces']} pieces),"
             f" {fs['candidates']} candidates, {fs['contacts_used_mean']} contacts used, "
             f"{fs['steps']} steps",
             f"{'':<28}{'median [us]':>12}{'p99 [us]':>12}"]
    for label, key in (("step (GraspEKF.step)", "step"), ("  contacts (GJK + FK + J)", "contacts"),
                       ("    of which FK + Jacobians", "kinematics_jacobians"),
                       ("  torque stage + selection", "torque"),
                       ("  EKF predict + update", "ekf_linalg")):
        lines.append(f"{label:<28}{fs[key]['median_us']:>12.1f}{fs[key]['p99_us']:>12.1f}")
    dc = r.get("fusion_step_default_config")
    if dc is not None:
        lines.append(f"{'step, default config':<28}{dc['median_us']:>12.1f}"
                     f"{dc['p99_us']:>12.1f}  ({dc['iterations']} update iterations)")
    rp = r["replay"]
    lines.append(f"replay {rp['mode']} on {rp['recording']} ({rp['duration_s']:.1f} s): "
                 f"{rp['x_real_time_total']:.1f}x real time "
                 f"({rp['x_real_time_estimator']:.1f}x estimator only)")
    at = r.get("apriltag")
    if at is not None:
        lines.append(f"AprilTag detection ({at['width']}x{at['height']}, {at['images']} images "
                     f"of {Path(at['recording']).name}, {at['tags_mean']} tags): median "
                     f"{at['median_ms']:.2f} ms, p99 {at['p99_ms']:.2f} ms")
    t = r["targets"]
    lines.append(f"targets: step p99 <= {t['step_p99_us']:.0f} us, replay >= "
                 f"{t['replay_x_real_time']:.0f}x real time, AprilTag <= "
                 f"{t.get('apriltag_ms', 15.0):.0f} ms per image")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from graspstate.benchmark import run_bench
    from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
    from graspstate.common.models.objects import ObjectModel

    if args.steps < 10:
        print("graspstate bench: --steps must be >= 10", file=sys.stderr)
        return 2
    try:
        hand = HandModel.from_urdf(args.hand or DEFAULT_HAND_URDF)
        obj = ObjectModel.load(args.object)
        report = run_bench(hand, obj, args.steps, args.recording, args.apriltag_recording)
    except (RecordingError, ValueError, OSError) as exc:
        print(f"graspstate bench: {exc}".replace("\n", " "), file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else format_report(report))
    return 0
