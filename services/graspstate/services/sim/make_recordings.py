"""Write the shipped recordings and the documentation images (``make recordings``).

``python -m graspstate.services.sim.make_recordings [--only NAME ...] [--duration S]`` writes
``recordings/<scenario>.mcap`` for the five experiments (fixed seeds, 20 s each) and renders
``docs/images/contact_sheet.png`` (first and last camera frame of each scenario) and
``docs/images/hand_<object>.png`` (the hand holding each object, seen from a nicer viewpoint).
Deterministic: the same code gives the same messages and pixels.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from graspstate.common.log import get_logger, setup_logging
from graspstate.common.messages import Image, Message
from graspstate.common.recording import RecordingReader
from graspstate.services.sim import render, scenarios
from graspstate.services.sim.core import SimConfig, Simulation
from graspstate.services.sim.runner import run_to_recording

_LOG = get_logger("sim.make_recordings")
# Relative to the working directory: make runs this from the repository's top folder.
RECORDINGS = Path("recordings")
IMAGES = Path("docs") / "images"
SEEDS = {"ketchup": 1, "brush": 2, "water": 3, "shampoo": 4, "pen": 5}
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
        if self.image is not None or not key.endswith("sim/ground_truth"):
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
        config = SimConfig(duration_s=duration_s or scenario.duration_s, seed=SEEDS[name])
        portrait = _Portrait(name, min(config.duration_s, scenario.lift_from_s + 3.0))
        run_to_recording(name, RECORDINGS / f"{name}.mcap", config, observer=portrait)
        if portrait.image is not None:
            render.write_png(IMAGES / f"hand_{scenario.object_name}.png", portrait.image)
    sheet = [(name, *first_and_last_frames(RECORDINGS / f"{name}.mcap"))
             for name in scenarios.SCENARIO_NAMES if (RECORDINGS / f"{name}.mcap").exists()]
    if sheet:
        render.write_png(IMAGES / "contact_sheet.png", render.contact_sheet(sheet))
        _LOG.info("wrote %s", IMAGES / "contact_sheet.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=scenarios.SCENARIO_NAMES,
                        default=list(scenarios.SCENARIO_NAMES), help="scenarios to make")
    parser.add_argument("--duration", type=float, default=None, help="seconds (default 20)")
    args = parser.parse_args(argv)
    setup_logging()
    make(args.only, args.duration)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
