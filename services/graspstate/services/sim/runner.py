"""Run a scenario and write its messages to an MCAP recording (``graspstate sim`` does this).

Keys written (namespace ``graspstate`` by default), with their message types:

- ``scene/init`` (SceneInit): once, at the first stamp;
- ``hand/joint_state`` (JointState): measured joints (bias + noise) and torques, at the joint rate;
- ``camera/info`` (CameraInfo) and ``camera/image`` (Image, JPEG): at the camera rate, same stamp;
- ``truth/<ns>/run`` (RunTruth): once, what this run's variant and realism draws are;
- ``truth/<ns>/ground_truth`` (GroundTruth): the object pose in P, true joints, biases, touching
  links. Truth keys lie outside the namespace: no estimator-side ``<ns>/**`` subscription sees
  them.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from graspstate.common.log import get_logger
from graspstate.common.messages import GroundTruth, Message, SceneInit
from graspstate.common.recording import RecordingWriter
from graspstate.services.sim import scenarios
from graspstate.services.sim.core import SimConfig, Simulation

_LOG = get_logger("sim")

Progress = Callable[[float, float], None]  # (simulated s, total s)
# Called after each message is written, while the simulation state is that of the message.
Observer = Callable[[Simulation, str, Message], None]


@dataclass(frozen=True)
class RunStats:
    """What one run produced: message count, simulated and wall-clock seconds, file size."""

    messages: int
    sim_s: float
    wall_s: float
    bytes: int

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s if self.wall_s > 0.0 else float("inf")


class TruthCollector:
    """An :data:`Observer` that keeps a run's ground truth and start stamp, for the
    experiment's checks (:func:`graspstate.services.sim.experiment_checks.check_experiment`)."""

    def __init__(self) -> None:
        self.samples: list[GroundTruth] = []
        self.start_ns = 0

    def __call__(self, sim: Simulation, key: str, msg: Message) -> None:
        if isinstance(msg, GroundTruth):
            self.samples.append(msg)
        elif isinstance(msg, SceneInit):
            self.start_ns = msg.stamp_ns


def run_to_recording(scenario_name: str, out: Path, config: SimConfig,
                     progress: Progress | None = None, progress_every_s: float = 0.25,
                     observer: Observer | None = None,
                     simulation: Simulation | None = None) -> RunStats:
    """Simulate ``scenario_name`` with ``config`` and write every message to ``out`` (MCAP);
    ``simulation`` (built from the same scenario and config) lets a caller keep its state."""
    sim = simulation or Simulation(scenarios.get(scenario_name), config)
    t0 = time.perf_counter()
    count = 0
    next_report = 0
    every_steps = max(1, round(progress_every_s * sim.n_steps / sim.duration_s))
    # closing(): if a write raises, the generator's finally still closes the renderer.
    with RecordingWriter(out) as writer, contextlib.closing(sim.messages()) as stream:
        for key, msg in stream:
            writer.write(key, msg)
            count += 1
            if observer is not None:
                observer(sim, key, msg)
            if progress is not None and sim.step_index >= next_report:
                next_report = sim.step_index + every_steps
                if sim.step_index < sim.n_steps:  # the end is reported once, below
                    progress(sim.time_s, sim.duration_s)
    if progress is not None:
        progress(sim.duration_s, sim.duration_s)
    wall = time.perf_counter() - t0
    stats = RunStats(count, sim.duration_s, wall, out.stat().st_size)
    _LOG.info("%s: %d messages, %.1f s simulated in %.1f s (%.2fx real time), %.2f MB -> %s",
              scenario_name, count, stats.sim_s, wall, stats.real_time_factor,
              stats.bytes / 1e6, out)
    return stats
