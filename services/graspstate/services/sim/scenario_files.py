"""Scenarios defined as data: a YAML file read into a :class:`~.scenarios.Scenario`.

``graspstate sim --scenario FILE.yaml [--hand URDF] [--object NAME|DIR]`` runs one. Every key is
checked: an unknown key, a missing one, a value of the wrong kind, and a joint that the hand does
not have (or a target outside its limits) raise :class:`ScenarioFileError`, whose message names
the file and the key (``keyframes[2].joints.f1_prox``). Shipped files: :data:`SCENARIOS_DIR`.

The format (units in the key names; frames as in :mod:`.scenarios`: W the world, z up, the
table top at z = 0; P the palm, the hand URDF's root link)::

    name: tripod3_water            # what SceneInit and the reports call the run
    description: ...               # optional
    hand: tripod3                  # optional: the hand the joints are written for, a shipped
                                   # hand's name or a URDF path (relative to this file); the
                                   # project hand if absent; --hand overrides
    object: water                  # a shipped object's name, its folder (relative to this
                                   # file) or a user-data object's name (models add-object);
                                   # --object overrides
    palm:                          # X_WP at the start: position (m) and roll-pitch-yaw (deg,
      position_m: [0.0, 0.0, 0.09] # R = Rz Ry Rx)
      rpy_deg: [-90.0, 0.0, 0.0]
    object_pose:                   # X_WO at the start; frame: world (default) or palm (then it
      frame: world                 # is X_PO, relative to the start palm pose)
      position_m: [0.0, 0.05, 0.105]
      rpy_deg: [0.0, 0.0, 0.0]     # optional, default 0
    postures:                      # optional: named joint targets (rad) keyframes refer to
      open: {f1_prox: -0.2}
    keyframes:                     # in time order; joints not named are 0 rad
      - {t_s: 0.0, posture: open}
      - {t_s: 2.0, posture: open, joints: {f1_dist: 1.0}, arm_W: [0.0, 0.0, 0.06]}
                                   # joints: targets (rad) over the posture's; arm_W: the palm's
                                   # displacement from its start (m, in W)
    camera: {pos_W: [0.15, 0.38, 0.37], target_W: [0.04, 0.05, 0.15]}  # optional; also
                                   # fovy_deg, width, height
    held_from_s: 2.5               # the object is held from then on (the checks use it)
    lift_from_s: 2.5               # optional (default held_from_s): the arm starts lifting
    duration_s: 6.0
    torque_scale: 0.5              # optional (0.4): actuator force limit / URDF effort
    object_friction: 1.0           # optional: sliding friction (default: the object model's)
    init_offset:                   # optional: the initial estimate's error, in P, applied to
      translation_mm: [8, 0, 12]   # the true start pose (translation mm, rotation vector deg)
      rotation_deg: [0, 0, 0]
    windows: {grasp: [0.0, 2.5]}   # optional: named phases (s)
    motion_window: grasp           # optional: the window with the experiment's motion
    supports:                      # optional: boxes on the table, half sizes and centres (m, W)
      - {half_m: [0.02, 0.02, 0.01], pos_W: [0.1, 0.0, 0.01]}
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from graspstate.common import frames
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel, resolve_hand_urdf
from graspstate.common.models.objects import OBJECT_NAMES, ObjectModel, ObjectModelError
from graspstate.common.resources import package_path
from graspstate.services.sim.scenarios import SIDE_CAMERA, Keyframe, Scenario
from graspstate.services.sim.scene import CameraSpec

SCENARIOS_DIR: Path = package_path("graspstate.services.sim", "scenarios")

_TOP_KEYS = {"name": True, "description": False, "hand": False, "object": True, "palm": True,
             "object_pose": True, "postures": False, "keyframes": True, "camera": False,
             "held_from_s": True, "lift_from_s": False, "duration_s": True,
             "torque_scale": False, "object_friction": False, "init_offset": False,
             "windows": False, "motion_window": False, "supports": False}  # key -> required


class ScenarioFileError(ValueError):
    """A scenario file that cannot be read; the message names the file and the key."""


class _Reader:
    """Typed access to one file's values; every error names the file and the key path."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, where: str, what: str) -> ScenarioFileError:
        return ScenarioFileError(f"{self.path}: {where}: {what}" if where
                                 else f"{self.path}: {what}")

    def mapping(self, value: Any, where: str, keys: Mapping[str, bool] | None = None
                ) -> dict[str, Any]:
        """``value`` as a mapping; with ``keys`` (key -> required), no other and none missing."""
        if not isinstance(value, dict):
            raise self.fail(where, f"expected a mapping, got {type(value).__name__}")
        out = {str(k): v for k, v in value.items()}
        if keys is not None:
            unknown = sorted(set(out) - set(keys))
            if unknown:
                raise self.fail(_join(where, unknown[0]), "unknown key (known: "
                                f"{', '.join(sorted(keys))})")
            missing = [k for k, req in keys.items() if req and k not in out]
            if missing:
                raise self.fail(_join(where, missing[0]), "missing")
        return out

    def number(self, value: Any, where: str, *, positive: bool = False,
               nonneg: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(where, f"expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(where, f"{v} is not finite")
        if positive and v <= 0.0:
            raise self.fail(where, f"{v:g}: expected > 0")
        if nonneg and v < 0.0:
            raise self.fail(where, f"{v:g}: expected >= 0")
        return v

    def vector(self, value: Any, where: str, n: int = 3) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise self.fail(where, f"expected a list of {n} numbers, got {value!r}")
        return tuple(self.number(v, f"{where}[{i}]") for i, v in enumerate(value))

    def vec2(self, value: Any, where: str) -> tuple[float, float]:
        v = self.vector(value, where, 2)
        return v[0], v[1]

    def vec3(self, value: Any, where: str) -> tuple[float, float, float]:
        v = self.vector(value, where, 3)
        return v[0], v[1], v[2]

    def text(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(where, f"expected a non-empty string, got {value!r}")
        return value.strip()

    def pose(self, value: Any, where: str, frame_key: bool = False) -> tuple[np.ndarray, str]:
        """A 4x4 pose from ``position_m`` and ``rpy_deg`` (and its ``frame``)."""
        keys = {"position_m": True, "rpy_deg": False} | ({"frame": False} if frame_key else {})
        m = self.mapping(value, where, keys)
        p = self.vector(m["position_m"], _join(where, "position_m"))
        rpy = self.vector(m.get("rpy_deg", [0.0, 0.0, 0.0]), _join(where, "rpy_deg"))
        frame = m.get("frame", "world")
        if frame not in ("world", "palm"):
            raise self.fail(_join(where, "frame"), f"{frame!r}: expected world or palm")
        X = frames.pose(frames.matrix_from_rpy(np.radians(rpy)), p)
        return X, frame

    def joints(self, value: Any, where: str) -> dict[str, float]:
        m = self.mapping(value, where)
        return {k: self.number(v, _join(where, k)) for k, v in m.items()}


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _resolve(text: str, base: Path) -> Path:
    p = Path(text).expanduser()
    return p if p.is_absolute() else (base / p)


def scenario_hand(path: Path | str) -> Path:
    """The hand URDF a scenario file names (``hand``), or the project hand if it names none."""
    path = Path(path)
    raw = _load_yaml(path)
    r = _Reader(path)
    if "hand" not in raw:
        return DEFAULT_HAND_URDF
    text = r.text(raw["hand"], "hand")
    candidate = _resolve(text, path.parent)
    try:
        return resolve_hand_urdf(candidate if candidate.is_file() else text)
    except FileNotFoundError as exc:
        raise r.fail("hand", str(exc)) from None


def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ScenarioFileError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ScenarioFileError(f"{path}: not valid YAML: {exc}") from exc
    return _Reader(path).mapping(raw, "", _TOP_KEYS)


def object_id(text: str, base: Path | None = None) -> str:
    """How a scenario (and so ``SceneInit.object_model``) names the object ``text``: a shipped
    object's name as given; an existing folder (relative to ``base``, default the working
    directory) as its absolute path, so that ``graspstate eval`` finds it from anywhere; else a
    name under the user data dir (:func:`~graspstate.common.models.objects.user_objects_dir`) as
    given. Raises :class:`~graspstate.common.models.objects.ObjectModelError` (naming where it
    looked) when none holds a loadable object."""
    if text in OBJECT_NAMES:
        return text
    folder = _resolve(text, base or Path.cwd())
    ident = str(folder.resolve()) if folder.is_dir() else text
    ObjectModel.load(ident)  # raises naming the places it looked; cached for the scene
    return ident


def _object(r: _Reader, text: str, base: Path) -> str:
    try:
        return object_id(text, base)
    except (ObjectModelError, OSError) as exc:
        raise r.fail("object", str(exc)) from None


def check_joints(scenario: Scenario, hand: HandModel, where: str = "") -> None:
    """Raise ``ValueError`` naming the keyframe and joint when ``scenario`` names a joint
    ``hand`` does not have or a target outside its limits (rad, or m for prismatic joints).

    ``where`` prefixes the message (a file name); default ``scenario NAME``. Joints of the hand
    that the scenario does not name are fine (held at 0)."""
    index = {n: i for i, n in enumerate(hand.joint_names)}
    prefix = f"{where}: " if where else f"scenario {scenario.name}: "
    named = sorted({n for kf in scenario.keyframes for n in kf.posture})
    missing = [n for n in named if n not in index]
    if missing:
        k, name = next((k, n) for k, kf in enumerate(scenario.keyframes) for n in kf.posture
                       if n not in index)
        raise ValueError(
            f"{prefix}keyframes[{k}].joints.{name}: hand {hand.name} ({hand.urdf_path.name}) "
            f"has no joint {name!r}; {len(missing)} of the {len(named)} joints the scenario "
            f"moves are not the hand's (its joints: {', '.join(hand.joint_names)}). A scenario "
            "is written for one hand: write one for this hand in a scenario file "
            "(graspstate sim --scenario FILE.yaml, docs/own_hand.md)")
    for k, kf in enumerate(scenario.keyframes):
        for name, value in kf.posture.items():
            lo, hi = hand.q_lower[index[name]], hand.q_upper[index[name]]
            if not lo <= value <= hi:
                raise ValueError(f"{prefix}keyframes[{k}].joints.{name}: {value:g} is outside "
                                 f"the joint's limits [{lo:g}, {hi:g}]")


def load_scenario(path: Path | str, hand: HandModel | None = None,
                  object_name: str | None = None) -> Scenario:
    """The scenario in the YAML file ``path`` (format in the module text).

    ``hand``: the hand the joints are checked against (default: the one the file names, else the
    project hand); ``object_name`` replaces the file's ``object`` (:func:`object_id`: a shipped
    name, a folder relative to the working directory, or a user-data object name; raises
    :class:`~graspstate.common.models.objects.ObjectModelError` if found nowhere). Raises
    :class:`ScenarioFileError` for a bad file.
    """
    path = Path(path)
    raw = _load_yaml(path)
    r = _Reader(path)
    base = path.parent
    name = r.text(raw["name"], "name")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise r.fail("description", "expected a string")
    if object_name is not None:
        obj = object_id(object_name)
    else:
        obj = _object(r, r.text(raw["object"], "object"), base)
    X_WP, _ = r.pose(raw["palm"], "palm")
    X_O, frame = r.pose(raw["object_pose"], "object_pose", frame_key=True)
    X_WO = X_WP @ X_O if frame == "palm" else X_O
    postures = {k: r.joints(v, f"postures.{k}")
                for k, v in r.mapping(raw.get("postures", {}), "postures").items()}
    keyframes = _keyframes(r, raw["keyframes"], postures)
    camera = _camera(r, raw["camera"]) if "camera" in raw else SIDE_CAMERA
    duration = r.number(raw["duration_s"], "duration_s", positive=True)
    held = r.number(raw["held_from_s"], "held_from_s", nonneg=True)
    lift = r.number(raw.get("lift_from_s", held), "lift_from_s", nonneg=True)
    for key, t in (("held_from_s", held), ("lift_from_s", lift)):
        if t > duration:
            raise r.fail(key, f"{t:g} s is after the end ({duration:g} s)")
    friction = raw.get("object_friction")
    windows = {str(k): r.vec2(v, f"windows.{k}")
               for k, v in r.mapping(raw.get("windows", {}), "windows").items()}
    for k, (a, b) in windows.items():
        if not 0.0 <= a <= b:
            raise r.fail(f"windows.{k}", f"[{a:g}, {b:g}] is not a time span")
    motion_window = raw.get("motion_window")
    if motion_window is not None and motion_window not in windows:
        raise r.fail("motion_window", f"{motion_window!r} is not one of the windows")
    supports_raw = raw.get("supports", [])
    if not isinstance(supports_raw, list):
        raise r.fail("supports", "expected a list")
    supports = []
    for i, item in enumerate(supports_raw):
        m = r.mapping(item, f"supports[{i}]", {"half_m": True, "pos_W": True})
        supports.append((r.vec3(m["half_m"], f"supports[{i}].half_m"),
                         r.vec3(m["pos_W"], f"supports[{i}].pos_W")))
    scenario = Scenario(
        name=name, object_name=obj, description=description.strip(), X_WP=X_WP, X_WO=X_WO,
        keyframes=keyframes, camera=camera, held_from_s=held, lift_from_s=lift,
        duration_s=duration,
        torque_scale=r.number(raw.get("torque_scale", 0.4), "torque_scale", positive=True),
        init_offset_P=_offset(r, raw["init_offset"]) if "init_offset" in raw else (0.0,) * 6,
        windows=windows,
        object_friction=None if friction is None else r.number(friction, "object_friction",
                                                                positive=True),
        supports=tuple(supports),
        motion_window=motion_window)
    if hand is None:
        hand = HandModel.from_urdf(scenario_hand(path))
    try:
        check_joints(scenario, hand, str(path))
    except ValueError as exc:
        raise ScenarioFileError(str(exc)) from None
    return scenario


def _keyframes(r: _Reader, value: Any, postures: dict[str, dict[str, float]]
               ) -> tuple[Keyframe, ...]:
    if not isinstance(value, list) or not value:
        raise r.fail("keyframes", "expected a non-empty list")
    out: list[Keyframe] = []
    for i, item in enumerate(value):
        where = f"keyframes[{i}]"
        m = r.mapping(item, where, {"t_s": True, "posture": False, "joints": False,
                                    "arm_W": False})
        t = r.number(m["t_s"], f"{where}.t_s", nonneg=True)
        if out and t < out[-1].t_s:
            raise r.fail(f"{where}.t_s", f"{t:g} s is before the previous keyframe's "
                         f"{out[-1].t_s:g} s")
        joints: dict[str, float] = {}
        if "posture" in m:
            key = m["posture"]
            if key not in postures:
                raise r.fail(f"{where}.posture", f"{key!r} is not one of the postures "
                             f"({', '.join(postures) or 'none defined'})")
            joints |= postures[key]
        joints |= r.joints(m.get("joints", {}), f"{where}.joints")
        out.append(Keyframe(t, joints, r.vec3(m.get("arm_W", [0.0, 0.0, 0.0]), f"{where}.arm_W")))
    return tuple(out)


def _camera(r: _Reader, value: Any) -> CameraSpec:
    m = r.mapping(value, "camera", {"pos_W": True, "target_W": True, "fovy_deg": False,
                                    "width": False, "height": False})
    pos, target = r.vector(m["pos_W"], "camera.pos_W"), r.vector(m["target_W"], "camera.target_W")
    size = {}
    for key in ("width", "height"):
        if key in m:
            v = m[key]
            if isinstance(v, bool) or not isinstance(v, int) or v < 16:
                raise r.fail(f"camera.{key}", f"{v!r}: expected an integer >= 16 (px)")
            size[key] = v
    return CameraSpec(pos_W=(pos[0], pos[1], pos[2]), target_W=(target[0], target[1], target[2]),
                      fovy_deg=r.number(m.get("fovy_deg", 45.0), "camera.fovy_deg",
                                        positive=True), **size)


def _offset(r: _Reader, value: Any) -> tuple[float, float, float, float, float, float]:
    m = r.mapping(value, "init_offset", {"translation_mm": False, "rotation_deg": False})
    t = r.vector(m.get("translation_mm", [0.0, 0.0, 0.0]), "init_offset.translation_mm")
    w = r.vector(m.get("rotation_deg", [0.0, 0.0, 0.0]), "init_offset.rotation_deg")
    return (t[0] * 1e-3, t[1] * 1e-3, t[2] * 1e-3,
            math.radians(w[0]), math.radians(w[1]), math.radians(w[2]))


def shipped_scenario_files() -> tuple[Path, ...]:
    """The scenario files shipped in :data:`SCENARIOS_DIR`, sorted."""
    return tuple(sorted(SCENARIOS_DIR.glob("*.yaml"))) if SCENARIOS_DIR.is_dir() else ()
