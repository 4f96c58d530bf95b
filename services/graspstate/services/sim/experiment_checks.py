"""Is a simulated run a valid run of its experiment? One function, :func:`check_experiment`.

It reads the ground truth of a run (object pose in the palm frame P, touching links) and the
scenario's own phase fields (``held_from_s``, ``lift_from_s``, ``windows``, ``motion_window``,
``supports``); no time is written here, so a time-warped variant of a scenario is checked with
its own warped fields. Thresholds are in mm and deg (reports), computed from SI values.

Every experiment: from ``held_from_s`` on, the object stays in the hand (drift in P < 30 mm), at
least two hand links touch it in more than 95 % of the samples, and at the end it is off the
table (lifted). Then the experiment's own motion (see :data:`MOTION_CHECKS`), for a scenario
that names one (``Scenario.motion_check``: the paper's five; a scenario file has none).

Hand links are taken from the hand's model, not by name: the palm is its root link, the
fingertips its leaf links (``HandModel.root_link``, ``HandModel.leaf_links``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames
from graspstate.common.messages import GroundTruth
from graspstate.common.models.hand import DEFAULT_HAND_URDF, HandModel
from graspstate.services.sim.scenarios import Scenario

F64 = NDArray[np.float64]
MAX_DRIFT_M = 0.030
MIN_TOUCHED_SHARE = 0.95
MIN_LIFT_M = 0.010  # the object's lowest point above the table at the end
MIN_TILT_DEG = 5.0
MIN_TURN_DEG = 15.0
MIN_SLIDE_M = 0.030
MAX_PUSH_HEIGHT_CHANGE_M = 0.005
MAX_PUSH_TILT_DEG = 5.0
MIN_REVERSALS = 3
REVERSAL_DEG = 5.0


@lru_cache(maxsize=1)
def _project_hand() -> HandModel:
    return HandModel.from_urdf(DEFAULT_HAND_URDF)


class _Run:
    """Ground truth of a run with times (s) from the start stamp; the hand's palm (root link)
    and fingertip (leaf link) names."""

    def __init__(self, truth: Sequence[GroundTruth], start_ns: int,
                 hand: HandModel | None = None) -> None:
        hand = hand or _project_hand()
        self.palm = hand.root_link
        self.fingertips = frozenset(hand.leaf_links)
        self.truth = list(truth)
        self.t = np.array([(g.stamp_ns - start_ns) * 1e-9 for g in self.truth])
        self.X = np.array([g.X_PO.matrix() for g in self.truth]) if self.truth else np.zeros(
            (0, 4, 4))

    def between(self, t0: float, t1: float) -> NDArray[np.int64]:
        return np.flatnonzero((self.t >= t0) & (self.t <= t1))


def _rotation_deg(Xa: F64, Xb: F64) -> float:
    return float(np.degrees(frames.pose_error(Xa, Xb)[1]))


def _up_P(sc: Scenario) -> F64:
    """The world's vertical in P at the start (the palm only translates in every scenario)."""
    return np.asarray(sc.X_WP[:3, :3].T @ np.array([0.0, 0.0, 1.0]))


def count_reversals(heading_deg: F64, travel_deg: float = REVERSAL_DEG) -> int:
    """Turning points of ``heading_deg`` with at least ``travel_deg`` on either side."""
    reversals, extreme, direction = 0, float(heading_deg[0]), 0.0
    for h in heading_deg[1:]:
        if direction == 0.0:
            if abs(h - extreme) >= travel_deg:
                direction, extreme = float(np.sign(h - extreme)), float(h)
        elif (h - extreme) * direction > 0.0:
            extreme = float(h)
        elif abs(h - extreme) >= travel_deg:
            direction, extreme, reversals = -direction, float(h), reversals + 1
    return reversals


def _window(sc: Scenario) -> tuple[float, float]:
    if sc.motion_window is None or sc.motion_window not in sc.windows:
        raise ValueError(f"scenario {sc.name}: no motion window")
    return sc.windows[sc.motion_window]


def _non_distal(run: _Run, idx: NDArray[np.int64]) -> set[str]:
    return {k for i in idx for k in run.truth[i].contact_links if k not in run.fingertips}


def _palm_share(run: _Run, idx: NDArray[np.int64]) -> float:
    if not len(idx):
        return 0.0
    return float(np.mean([run.palm in run.truth[i].contact_links for i in idx]))


def _ketchup(sc: Scenario, run: _Run) -> list[str]:
    out = []
    tilt = max(_rotation_deg(run.X[0], X) for X in run.X)
    if tilt < MIN_TILT_DEG:
        out.append(f"ketchup: tilts {tilt:.1f} deg in the hand (< {MIN_TILT_DEG:g})")
    held = run.between(sc.held_from_s, np.inf)
    if _palm_share(run, held) < 0.5:
        out.append(f"ketchup: palm touches in {_palm_share(run, held):.0%} of the held samples")
    return out


def _brush(sc: Scenario, run: _Run) -> list[str]:
    out = []
    idx = run.between(*_window(sc))
    turn = max(_rotation_deg(run.X[idx[0]], run.X[i]) for i in idx)
    if turn < MIN_TURN_DEG:
        out.append(f"brush: turns {turn:.1f} deg in the hand (< {MIN_TURN_DEG:g})")
    others = _non_distal(run, run.between(sc.held_from_s, np.inf))
    if others:
        out.append(f"brush: not a fingertip grasp, also touched by {sorted(others)}")
    return out


def _water(sc: Scenario, run: _Run) -> list[str]:
    out = []
    before = run.between(0.0, sc.held_from_s)
    slide = float(np.linalg.norm(run.X[before[-1], :3, 3] - run.X[0, :3, 3]))
    if slide < MIN_SLIDE_M:
        out.append(f"water: slides {slide * 1e3:.0f} mm before the grasp (< 30)")
    push = run.between(*_window(sc))
    up = _up_P(sc)
    heights = run.X[push, :3, 3] @ up
    if np.ptp(heights) > MAX_PUSH_HEIGHT_CHANGE_M:
        out.append(f"water: height changes {np.ptp(heights) * 1e3:.1f} mm while pushed")
    tilt = max(float(np.degrees(np.arccos(np.clip(run.X[i, :3, 2] @ up, -1.0, 1.0))))
               for i in push)
    if tilt > MAX_PUSH_TILT_DEG:
        out.append(f"water: tilts {tilt:.1f} deg from upright while pushed")
    held = run.between(sc.held_from_s, np.inf)
    if _palm_share(run, held) < 0.5:
        out.append(f"water: palm touches in {_palm_share(run, held):.0%} of the held samples")
    return out


def _pen(sc: Scenario, run: _Run) -> list[str]:
    out = []
    idx = run.between(*_window(sc))
    axis = run.X[idx, :3, 2]  # the pen's long axis z_O in P; heading about z_P
    heading = np.degrees(np.unwrap(np.arctan2(axis[:, 0], axis[:, 1])))
    n = count_reversals(heading)
    if n < MIN_REVERSALS:
        out.append(f"pen: {n} heading reversals of >= {REVERSAL_DEG:g} deg "
                   f"(< {MIN_REVERSALS}); range {np.ptp(heading):.1f} deg")
    others = _non_distal(run, run.between(sc.held_from_s, np.inf))
    if others:
        out.append(f"pen: not a fingertip grasp, also touched by {sorted(others)}")
    if sc.supports:
        out.append("pen: picked from supports, not from the bare table")
    return out


MOTION_CHECKS: dict[str, Callable[[Scenario, _Run], list[str]]] = {
    "ketchup": _ketchup, "brush": _brush, "water": _water, "pen": _pen,
    "shampoo": lambda sc, run: [],
}


def check_experiment(scenario: Scenario, truth: Sequence[GroundTruth],
                     start_ns: int, hand: HandModel | None = None) -> list[str]:
    """Problems (human-readable) that make ``truth`` not a valid run of ``scenario``; empty when
    it is one. ``start_ns`` is the run's start stamp (``SceneInit.stamp_ns``); ``hand`` the
    simulated hand (default: the project hand)."""
    run = _Run(truth, start_ns, hand)
    sc = scenario
    if len(run.truth) < 2:
        return [f"{sc.name}: no ground truth"]
    held = run.between(sc.held_from_s, np.inf)
    if len(held) == 0:
        return [f"{sc.name}: the run ends before the object is held ({sc.held_from_s:g} s)"]
    out: list[str] = []
    drift = max(float(np.linalg.norm(run.X[i, :3, 3] - run.X[held[0], :3, 3])) for i in held)
    if drift >= MAX_DRIFT_M:
        out.append(f"{sc.name}: object moves {drift * 1e3:.0f} mm in the hand (>= 30)")
    touched = float(np.mean([len(run.truth[i].contact_links) >= 2 for i in held]))
    if touched <= MIN_TOUCHED_SHARE:
        out.append(f"{sc.name}: two or more links touch in only {touched:.0%} of the samples")
    # Lifted: the object's start height above the table, plus the arm's lift, is where it is.
    up = _up_P(sc)
    rise = float((run.X[-1, :3, 3] - run.X[0, :3, 3]) @ up)
    arm_rise = float(sc.keyframes[-1].arm_W[2] - sc.keyframes[0].arm_W[2])
    if arm_rise + rise < MIN_LIFT_M:
        out.append(f"{sc.name}: not lifted ({(arm_rise + rise) * 1e3:.0f} mm above its start)")
    if sc.motion_check is None:
        return out
    if sc.motion_check not in MOTION_CHECKS:
        raise ValueError(f"scenario {sc.name}: unknown motion check {sc.motion_check!r} "
                         f"(known: {', '.join(MOTION_CHECKS)})")
    return out + MOTION_CHECKS[sc.motion_check](sc, run)


def figures(scenario: Scenario, truth: Sequence[GroundTruth], start_ns: int,
            hand: HandModel | None = None) -> dict[str, float]:
    """The measured figures behind :func:`check_experiment` (mm, deg, shares), for reports."""
    run = _Run(truth, start_ns, hand)
    sc = scenario
    out: dict[str, float] = {}
    held = run.between(sc.held_from_s, np.inf)
    out["drift_mm"] = 1e3 * max(float(np.linalg.norm(run.X[i, :3, 3] - run.X[held[0], :3, 3]))
                                for i in held)
    out["touched_share"] = float(np.mean([len(run.truth[i].contact_links) >= 2 for i in held]))
    out["palm_share"] = _palm_share(run, held)
    out["tilt_deg"] = max(_rotation_deg(run.X[0], X) for X in run.X)
    if sc.motion_window in sc.windows:
        idx = run.between(*_window(sc))
        out["turn_deg"] = max(_rotation_deg(run.X[idx[0]], run.X[i]) for i in idx)
        axis = run.X[idx, :3, 2]
        heading = np.degrees(np.unwrap(np.arctan2(axis[:, 0], axis[:, 1])))
        out["reversals"] = float(count_reversals(heading))
        out["heading_range_deg"] = float(np.ptp(heading))
    before = run.between(0.0, sc.held_from_s)
    out["slide_mm"] = 1e3 * float(np.linalg.norm(run.X[before[-1], :3, 3] - run.X[0, :3, 3]))
    return out
