"""Write the shipped recordings and the documentation images (``make recordings``), or a run set.

``python -m graspstate.services.sim.make_recordings [--only NAME ...] [--duration S]`` writes
``recordings/<scenario>.mcap`` for the five experiments (variant 0, fixed seeds, realism
``paper``, 20 s each) and renders ``docs/images/contact_sheet.png`` (first and last camera frame
of each scenario) and ``docs/images/hand_<object>.png`` (the hand holding each object, seen from a
nicer viewpoint). Deterministic: the same code gives the same messages and pixels.

``... --set tuning|reporting --out DIR [--no-camera] [--jobs J]`` simulates every run of that set
(``recordings/sets.yaml``) for every experiment into ``DIR/<scenario>_v<K>_s<seed>.mcap``, checks
each with the experiment's checks and writes ``DIR/set.json`` (run, valid, problems) and
``DIR/valid.txt`` (the paths of the valid runs, one per line).
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from graspstate.common.log import get_logger, setup_logging
from graspstate.common.messages import Image, Message
from graspstate.common.recording import RecordingReader
from graspstate.services.sim import render, scenarios
from graspstate.services.sim.core import SimConfig, Simulation
from graspstate.services.sim.experiment_checks import check_experiment
from graspstate.services.sim.run_sets import SETS_FILE, RunSpec, load_sets
from graspstate.services.sim.runner import TruthCollector, run_to_recording

_LOG = get_logger("sim.make_recordings")
# Relative to the working directory: make runs this from the repository's top folder.
RECORDINGS = Path("recordings")
IMAGES = Path("docs") / "images"
SEEDS = {"ketchup": 1, "brush": 2, "water": 3, "shampoo": 4, "pen": 5}
SHIPPED_REALISM = "paper"
PORTRAIT_SIZE = (800, 600)  # width, height of the hand_<object>.png renders
# Free-camera azimuth and elevation (deg) of each portrait, chosen to show the grasp.
PORTRAIT_VIEW = {"ketchup": (-120.0, -20.0), "brush": (-120.0, -15.0), "water": (-120.0, -20.0),
                 "shampoo": (-120.0, -20.0), "pen": (-140.0, -35.0)}


class _Portrait:
    """Renders the hand holding the object once, at a chosen simulated time."""

    def __init__(self, name: str, at_s: float) -> None:
        self.name, self.at_s = name, at_s
        self.image: np.ndarray | None = None

    def __call__(self, sim: Simulation, key: str, msg: Message) -> None:
        if self.image is not None or not key.endswith("/ground_truth"):
            return
        if sim.time_s < self.at_s:
            return
        sc = sim.scene
        lookat = 0.5 * (sc.palm_pose(sim.data)[:3, 3] + sc.object_pose(sim.data)[:3, 3])
        az, el = PORTRAIT_VIEW[self.name]
        with render.CameraRenderer(sc.model, *PORTRAIT_SIZE) as r:
            self.image = r.render(sim.data, render.free_camera(lookat, 0.42, az, el))


def first_and_last_frames(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The first and last camera images of a recording, decoded to RGB."""
    frames: list[Image] = []
    with RecordingReader(path) as reader:
        keys = [c.key for c in reader.channels() if c.key.endswith("camera/image")]
        for m in reader.messages(keys=keys):
            if isinstance(m.message, Image):
                frames.append(m.message)
    if not frames:
        raise RuntimeError(f"{path}: no camera images")

    def rgb(img: Image) -> np.ndarray:
        bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise RuntimeError(f"{path}: a camera image (stamp {img.stamp_ns}) does not decode")
        return np.ascontiguousarray(bgr[:, :, ::-1])

    return rgb(frames[0]), rgb(frames[-1])


def make(names: list[str], duration_s: float | None) -> None:
    """Write the recordings and portraits of ``names``, then the contact sheet of every shipped
    recording (so ``--only`` does not drop the other scenarios from it)."""
    RECORDINGS.mkdir(exist_ok=True)
    for name in names:
        scenario = scenarios.get(name)
        config = SimConfig(duration_s=duration_s, seed=SEEDS[name], variant=0,
                           realism=SHIPPED_REALISM)
        end_s = duration_s or scenario.duration_s
        portrait = _Portrait(name, min(end_s, scenario.lift_from_s + 3.0))
        truth = TruthCollector()

        def observe(sim: Simulation, key: str, msg: Message, portrait: _Portrait = portrait,
                    truth: TruthCollector = truth) -> None:
            portrait(sim, key, msg)
            truth(sim, key, msg)

        run_to_recording(name, RECORDINGS / f"{name}.mcap", config, observer=observe)
        if duration_s is None:
            problems = check_experiment(scenario, truth.samples, truth.start_ns)
            if problems:
                raise RuntimeError(f"{name}: not a valid experiment: {'; '.join(problems)}")
        if portrait.image is not None:
            render.write_png(IMAGES / f"hand_{scenario.object_name}.png", portrait.image)
    sheet = [(name, *first_and_last_frames(RECORDINGS / f"{name}.mcap"))
             for name in scenarios.SCENARIO_NAMES if (RECORDINGS / f"{name}.mcap").exists()]
    if sheet:
        render.write_png(IMAGES / "contact_sheet.png", render.contact_sheet(sheet))
        _LOG.info("wrote %s", IMAGES / "contact_sheet.png")


def _simulate_run(job: tuple[str, RunSpec, str, Path, bool]) -> dict[str, Any]:
    """One run of a set (in a worker process): simulate, check, describe."""
    name, run, level, out_dir, camera = job
    config = SimConfig(seed=run.seed, variant=run.variant, realism=level, camera=camera)
    sim = Simulation(scenarios.get(name), config)
    truth = TruthCollector()
    path = out_dir / run.file_name(name)
    stats = run_to_recording(name, path, config, observer=truth, simulation=sim)
    problems = check_experiment(sim.scenario, truth.samples, truth.start_ns)
    return {"scenario": name, "variant": run.variant, "seed": run.seed, "realism": level,
            "file": path.name, "valid": not problems, "problems": problems,
            "wall_s": round(stats.wall_s, 2), "bytes": stats.bytes}


def make_set(set_name: str, out_dir: Path, names: list[str], camera: bool, jobs: int,
             sets_file: Path = SETS_FILE) -> list[dict[str, Any]]:
    """Simulate every run of ``set_name`` for ``names`` into ``out_dir``; returns (and writes to
    ``out_dir/set.json``) one entry per run with its validity."""
    sets = load_sets(sets_file)
    if set_name not in sets:
        raise ValueError(f"{sets_file}: no set `{set_name}` (sets: {', '.join(sets)})")
    chosen = sets[set_name]
    out_dir.mkdir(parents=True, exist_ok=True)
    work = [(n, r, chosen.realism, out_dir, camera) for r in chosen.runs for n in names]
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        results = list(pool.map(_simulate_run, work))
    (out_dir / "set.json").write_text(json.dumps(results, indent=1) + "\n")
    # For `graspstate eval $(cat DIR/valid.txt) ...`: the runs that are valid experiments.
    (out_dir / "valid.txt").write_text("".join(f"{out_dir / r['file']}\n" for r in results
                                               if r["valid"]))
    for r in results:
        state = "valid" if r["valid"] else "INVALID: " + "; ".join(map(str, r["problems"]))
        _LOG.info("%s: %s", r["file"], state)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=scenarios.SCENARIO_NAMES,
                        default=list(scenarios.SCENARIO_NAMES), help="scenarios to make")
    parser.add_argument("--duration", type=float, default=None, help="seconds (default 20)")
    parser.add_argument("--set", default=None, metavar="NAME",
                        help="simulate a run set of recordings/sets.yaml instead")
    parser.add_argument("--out", type=Path, default=None, help="output folder of --set")
    parser.add_argument("--no-camera", action="store_true", help="--set without images")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="worker processes for --set (default: one per core)")
    args = parser.parse_args(argv)
    setup_logging()
    if args.set is None:
        make(args.only, args.duration)
        return 0
    if args.out is None:
        parser.error("--set needs --out DIR")
    try:
        results = make_set(args.set, args.out, args.only, not args.no_camera, args.jobs)
    except ValueError as exc:
        parser.error(str(exc))
    return 0 if all(r["valid"] for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
