"""The simulation loop: step MuJoCo, run the scripted controller, emit driver-like messages.

:class:`Simulation` yields ``(key, message)`` pairs in time order (full keys, e.g.
``graspstate/hand/joint_state``); :mod:`graspstate.services.sim.runner` writes them to a
recording. One physics step of ``TIMESTEP_S`` at time ``t`` is split as MuJoCo allows
(``mj_step1`` / ``mj_step2``) so that everything stamped ``t`` describes one instant:

1. the scripted arm sets the palm pose of time ``t`` (the mocap body);
2. ``mj_step1``: kinematics and contacts of the state at ``t``; read joints, object and palm
   poses, touching links; render the camera if a frame is due (capture time ``t``);
3. the scripted fingers set the joint targets of time ``t``;
4. ``mj_step2``: actuator torques at ``t`` (read them now), then integrate to ``t + dt``.

Stamps: ``start_ns + k * dt`` for step ``k``. Rates: the joint rate must divide the physics rate
(1 kHz); ground truth comes every ``round(joint_rate / truth_rate)``-th joint sample; a camera
frame at the first step at or after each multiple of the camera period.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames
from graspstate.common.messages import Message, truth_key
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.common.models.hand import hand_model_id as hand_id
from graspstate.services.sim import driver as drv
from graspstate.services.sim import realism as rl
from graspstate.services.sim.events import SlipDriver, SlipEvent
from graspstate.services.sim.render import CameraRenderer
from graspstate.services.sim.scenarios import Scenario
from graspstate.services.sim.scene import TIMESTEP_S, Scene, build_scene
from graspstate.services.sim.variants import VariantDraw, apply_variant, draw_variant

F64 = NDArray[np.float64]

START_NS = 1_700_000_000_000_000_000  # the robot's clock at the start of every run (fixed)


def hand_model_id(urdf: Path) -> str:
    """What SceneInit names as the hand model: a shipped hand by its file name
    (``graspstate_hand.urdf``, ``tripod3.urdf``: found in the installed package by whoever
    reads it), any other URDF by its absolute path (:func:`graspstate.common.models.hand.
    hand_model_id`)."""
    return hand_id(urdf)


@dataclass(frozen=True)
class SimConfig:
    """One run: duration (s; None: the scenario's, which a variant may lengthen), seed (sensor
    noise, biases and the realism draws), variant (the true motion,
    :mod:`graspstate.services.sim.variants`), realism level
    (:mod:`graspstate.services.sim.realism`), sensors, camera on/off, initial-estimate offset.

    ``init_offset`` is ``(dx, dy, dz, rx, ry, rz)`` (m, rad) in P, applied to the true start pose
    to make ``SceneInit.X_PO_init``; None takes the scenario's default (e.g. ketchup: 20 mm up).
    """

    duration_s: float | None = None
    seed: int = 0
    variant: int = 0
    realism: str = "paper"
    driver: drv.DriverConfig = field(default_factory=drv.DriverConfig)
    camera: bool = True
    init_offset: tuple[float, float, float, float, float, float] | None = None
    hand_urdf: Path = DEFAULT_HAND_URDF
    namespace: str = "graspstate"
    slip: SlipEvent | None = None  # a slip of the held object (graspstate.services.sim.events)

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.slip is not None:
            self.slip.check()
        if self.duration_s is not None and not (np.isfinite(self.duration_s)
                                                and self.duration_s > 0.0):
            raise ValueError(f"duration {self.duration_s} s: expected > 0")
        self.driver.check()
        for name in ("seed", "variant"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} {v!r}: expected an integer >= 0")
        rl.level(self.realism).check()
        step_ns = round(TIMESTEP_S * 1e9)
        period_ns = 1e9 / self.driver.joint_rate_hz
        if abs(period_ns / step_ns - round(period_ns / step_ns)) > 1e-9 or period_ns < step_ns:
            raise ValueError(f"joint rate {self.driver.joint_rate_hz:g} Hz: must divide the "
                             f"physics rate {1.0 / TIMESTEP_S:g} Hz")
        if self.driver.camera_rate_hz > 1.0 / TIMESTEP_S:
            raise ValueError(f"camera rate {self.driver.camera_rate_hz:g} Hz: above the "
                             f"physics rate {1.0 / TIMESTEP_S:g} Hz")
        if self.init_offset is not None and (len(self.init_offset) != 6
                                             or not np.all(np.isfinite(self.init_offset))):
            raise ValueError(f"init offset {self.init_offset}: expected 6 finite numbers")


class Simulation:
    """One scripted run of a scenario; iterate :meth:`messages` once."""

    def __init__(self, scenario: Scenario, config: SimConfig) -> None:
        config.check()
        self.config = config
        self.base_scenario = scenario
        # Streams 0-3 are the driver's (bias, joint noise, torque noise, pixels); 4 and 5 draw the
        # realism values and the scene's appearance, so neither changes the sensor noise.
        streams = np.random.SeedSequence(config.seed).spawn(6)
        hand = HandModel.from_urdf(config.hand_urdf)
        self.variant: VariantDraw = draw_variant(config.variant, list(hand.joint_names))
        self.scenario = apply_variant(scenario, self.variant)
        self.scene: Scene = build_scene(
            self.scenario.scene_spec(config.hand_urdf), realism=rl.level(config.realism),
            realism_rng=np.random.default_rng(streams[4]),
            appearance_rng=np.random.default_rng(streams[5]), hand=hand)
        self.data = mujoco.MjData(self.scene.model)
        # the model's sliding friction, which a slip lowers while it pushes (copied here, once:
        # a run left suspended mid-push must not hand its lowered values to the next)
        self._friction = self.scene.model.geom_friction[:, 0].copy()
        self.driver = drv.Driver(list(self.scene.hand.joint_names), config.driver, config.seed,
                                 self.scene.realism)
        self._step_ns = round(TIMESTEP_S * 1e9)
        self.duration_s = config.duration_s or self.scenario.duration_s
        self.n_steps = round(self.duration_s / TIMESTEP_S)
        self.step_index = 0
        self._joint_div = round(1e9 / config.driver.joint_rate_hz / self._step_ns)
        self._truth_div = self._joint_div * max(
            1, round(config.driver.joint_rate_hz / config.driver.truth_rate_hz))
        self._targets = self.scenario.target_table(self.scene.hand.joint_names)

    @property
    def time_s(self) -> float:
        """Simulated time (s) of the step whose messages are being yielded."""
        return self.step_index * TIMESTEP_S

    def key(self, suffix: str) -> str:
        return f"{self.config.namespace}/{suffix}"

    def truth_key(self, suffix: str) -> str:
        return truth_key(self.config.namespace, suffix)

    def initial_estimate(self, X_PO_true: F64) -> F64:
        """``X_PO_init`` for SceneInit: the true pose moved by the configured offset (in P)."""
        offset = (self.scenario.init_offset_P if self.config.init_offset is None
                  else self.config.init_offset)
        return drv.offset_pose(X_PO_true, np.asarray(offset, dtype=float))

    def messages(self) -> Generator[tuple[str, Message], None, None]:
        """Every message of the run, in stamp order (for equal stamps: scene, joints, truth,
        camera info, image)."""
        sc, d, dv = self.scene, self.data, self.driver
        sc.reset(d)
        camera = (CameraRenderer(sc.model, sc.spec.camera.width, sc.spec.camera.height)
                  if self.config.camera else None)
        cam_rate = self.config.driver.camera_rate_hz
        friction = self._friction
        sc.model.geom_friction[:, 0] = friction
        try:
            X_PO0 = frames.inverse(sc.palm_pose(d)) @ sc.object_pose(d)
            yield self.key(drv.KEY_SCENE), dv.scene_init(
                START_NS, self.scenario.name, hand_model_id(self.config.hand_urdf),
                self.scenario.object_name, self.initial_estimate(X_PO0))
            events = [] if self.config.slip is None else [self.config.slip.describe()]
            slip = None if self.config.slip is None else SlipDriver(self.config.slip)
            yield self.truth_key(drv.TRUTH_RUN), dv.run_truth(
                START_NS, self.scenario.name, self.variant, self.config.seed,
                np.asarray(sc.obj.mesh_vertices), events,
                list(sc.tag_X_OT))
            next_frame = 0
            for k in range(self.n_steps + 1):
                self.step_index = k
                t = k * TIMESTEP_S
                stamp = START_NS + k * self._step_ns
                sc.set_palm(d, self.scenario.palm_pose(t))
                mujoco.mj_step1(sc.model, d)
                out: list[tuple[str, Message]] = []
                joints_due = k % self._joint_div == 0
                q_true = sc.joint_positions(d)
                X_WP = sc.palm_pose(d)
                truth_due = k % self._truth_div == 0
                if truth_due:  # the state at t; the torques at t come from mj_step2 below
                    X_PO = frames.inverse(X_WP) @ sc.object_pose(d)
                    links = sc.contact_links(d)
                if camera is not None and k * self._step_ns >= next_frame * 1e9 / cam_rate:
                    next_frame = int(np.floor(k * self._step_ns * cam_rate / 1e9)) + 1
                    X_PC = frames.inverse(X_WP) @ sc.camera_pose(d)
                    rgb = camera.render(d, sc.camera_id)
                    info = dv.camera_info(stamp, rgb.shape[1], rgb.shape[0], sc.K, X_PC)
                    out += [(self.key(drv.KEY_INFO), info),
                            (self.key(drv.KEY_IMAGE), dv.image(stamp, rgb, t))]
                sc.set_targets(d, self._target(t))
                if slip is not None:
                    p_PO = (frames.inverse(X_WP) @ sc.object_pose(d))[:3, 3]
                    d.xfrc_applied[sc.object_body, :3] = slip.force_W(t, X_WP[:3, :3], p_PO)
                    scale = slip.event.friction_scale if slip.pushing else 1.0
                    sc.model.geom_friction[:, 0] = friction * scale  # from the next step on
                mujoco.mj_step2(sc.model, d)
                tau_true = sc.joint_torques(d)
                if truth_due:
                    out.insert(0, (self.truth_key(drv.TRUTH_SAMPLES),
                                   dv.ground_truth(stamp, X_PO, q_true, links, tau_true)))
                if joints_due:
                    yield self.key(drv.KEY_JOINTS), dv.joint_state(stamp, q_true, tau_true)
                yield from out
        finally:
            sc.model.geom_friction[:, 0] = friction
            if camera is not None:
                camera.close()

    def _target(self, t: float) -> F64:
        return self.scenario.joint_targets(t, self._targets)
