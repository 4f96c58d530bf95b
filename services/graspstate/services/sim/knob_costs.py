"""What each realism knob costs the estimator: ``none`` against ``LEVEL:KNOB`` on the same runs.

``python -m graspstate.services.sim.knob_costs --out DIR [--level paper] [--set reporting]
[--runs N] [--only NAME...] [--jobs J]`` simulates every experiment for each run of the set
(no camera: the joint modes do not read images) at realism ``none``, at ``LEVEL`` and at
``LEVEL:KNOB`` for each knob that reaches the joint measurements, evaluates the joint modes from
the recording's initial estimate, and prints one line per level: the median over runs of the
terminal position and rotation error (mm, deg) and its change from ``none``. The camera-side
knobs (extrinsics, image, appearance) do not enter the joint modes; the vision issue measures
them. Results also go to ``DIR/knob_costs.json``.
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import evaluate_recording
from graspstate.common.log import get_logger, setup_logging
from graspstate.services.sim import scenarios
from graspstate.services.sim.core import SimConfig
from graspstate.services.sim.run_sets import SETS_FILE, RunSpec, load_sets
from graspstate.services.sim.runner import run_to_recording

_LOG = get_logger("sim.knob_costs")
JOINT_KNOBS = ("object_scale", "object_shape", "link_lengths", "elastic_joints",
               "encoder_quantisation", "torque_errors")
MODES = (Mode.JOINTS, Mode.JOINTS_TORQUE)


def _one(job: tuple[str, RunSpec, str, Path]) -> dict[str, Any]:
    name, run, level, out_dir = job
    path = out_dir / f"{level.replace(':', '-')}_{run.file_name(name)}"
    if not path.exists():
        run_to_recording(name, path, SimConfig(seed=run.seed, variant=run.variant,
                                               realism=level, camera=False))
    res = evaluate_recording(path, MODES)
    return {"scenario": name, "variant": run.variant, "seed": run.seed, "level": level,
            "results": {r.mode: (r.terminal_pos_err_mm, r.terminal_rot_err_deg)
                        for r in res.results}}


def measure(out_dir: Path, level: str, set_name: str, jobs: int, names: list[str],
            max_runs: int | None = None) -> list[dict[str, Any]]:
    """Simulate and evaluate every (experiment, run, level) of the comparison."""
    runs = load_sets(SETS_FILE)[set_name].runs[:max_runs]
    levels = ["none", level, *(f"{level}:{k}" for k in JOINT_KNOBS)]
    out_dir.mkdir(parents=True, exist_ok=True)
    work = [(n, r, lv, out_dir) for lv in levels for r in runs for n in names]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(_one, work))


def table(rows: list[dict[str, Any]]) -> list[str]:
    """One line per level: median terminal errors per mode and the change from ``none``."""
    levels = list(dict.fromkeys(r["level"] for r in rows))
    med: dict[tuple[str, str], tuple[float, float]] = {}
    for lv in levels:
        for mode in (m.value for m in MODES):
            errs = np.array([r["results"][mode] for r in rows if r["level"] == lv])
            med[lv, mode] = (float(np.median(errs[:, 0])), float(np.median(errs[:, 1])))
    lines = []
    for lv in levels:
        parts = []
        for mode in (m.value for m in MODES):
            p, r = med[lv, mode]
            p0, r0 = med["none", mode]
            parts.append(f"{mode} {p:5.1f} mm ({p - p0:+5.1f}) {r:5.1f} deg ({r - r0:+5.1f})")
        lines.append(f"{lv:28s} " + " | ".join(parts))
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the recordings")
    parser.add_argument("--level", default="paper", help="realism level (default paper)")
    parser.add_argument("--set", default="reporting", help="run set (default reporting)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--only", nargs="+", choices=scenarios.SCENARIO_NAMES,
                        default=list(scenarios.SCENARIO_NAMES), help="experiments to use")
    parser.add_argument("--runs", type=int, default=None, help="the set's first N runs only")
    args = parser.parse_args(argv)
    setup_logging()
    rows = measure(args.out, args.level, args.set, args.jobs, args.only, args.runs)
    (args.out / "knob_costs.json").write_text(json.dumps(rows, indent=1) + "\n")
    n = len({(r["scenario"], r["variant"]) for r in rows})
    print(f"median terminal error over {n} runs (set {args.set}), change from realism none:")
    for line in table(rows):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
