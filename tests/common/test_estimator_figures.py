"""Regression figures of the estimator on shipped recordings: they fail when accuracy or
consistency gets worse than measured when the defaults were chosen (plus a margin).

The pinned values were measured with the default :class:`EkfConfig` (issue 9 defaults) by the
same functions as the tests, and carry a margin: +30 % on errors, +50 % on the NEES. The runs
are deterministic, so the margin only absorbs small legitimate changes (float order, a library
update); the regressions this guards against were larger (NEES 4-10 times, false torque contacts
two per sample, see docs/results.md "Estimator issue").

The perfect-start figures are not the issue's 2 mm / 1 deg: while the grasp closes the bottles
tilt and slide (7-22 deg for ketchup) and the estimate lags the truth by 3-12 mm and 4-12 deg
(the pen's 28 deg are its roll about its own axis, which no contact sees).
"""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import GraspEKF, Mode
from graspstate.common.evaluation import find_key, load_models
from graspstate.common.messages import GroundTruth, JointState, SceneInit
from graspstate.common.monte_carlo import MonteCarloResult, monte_carlo
from graspstate.common.recording import RecordingReader
from graspstate.common.torque_audit import audit_torque_contacts

REPO = Path(__file__).resolve().parents[2]
RECORDINGS = REPO / "recordings"
MC_SCENARIOS = ("ketchup", "shampoo", "water")
MC_DRAWS = 3
MC_DURATION_S = 8.0
# (scenario, mode) -> (median terminal position error mm, median rotation error deg, mean NEES),
# each the measured value plus the margin
def _pinned(pos_mm: float, rot_deg: float, nees: float) -> tuple[float, float, float]:
    return 1.3 * pos_mm, 1.3 * rot_deg, 1.5 * nees


MC_PINNED: dict[tuple[str, str], tuple[float, float, float]] = {
    # measured 2026-12-22 with contact_noise_period_s 0.7 (0.2 before: ketchup 22.4 / 5.3 / 36.7
    # and 22.9 / 5.1 / 38.0, shampoo 32.2 / 15.9 / 28.2 and 32.4 / 15.9 / 31.1, water 46.6 / 8.8 /
    # 31.4 and 42.3 / 8.7 / 33.5)
    ("ketchup", "joints"): _pinned(22.3, 5.3, 29.7),
    ("ketchup", "joints+torque"): _pinned(23.2, 7.0, 30.1),
    ("shampoo", "joints"): _pinned(34.6, 15.2, 19.6),
    ("shampoo", "joints+torque"): _pinned(34.6, 15.6, 20.7),
    ("water", "joints"): _pinned(29.3, 12.8, 22.7),
    ("water", "joints+torque"): _pinned(29.3, 12.9, 23.2),
}


@pytest.fixture(scope="module")
def small_monte_carlo() -> dict[str, MonteCarloResult]:
    paths = [RECORDINGS / f"{s}.mcap" for s in MC_SCENARIOS]
    results = monte_carlo(paths, (Mode.JOINTS, Mode.JOINTS_TORQUE), MC_DRAWS, seed=5,
                          duration_s=MC_DURATION_S, jobs=2)
    return {r.scenario: r for r in results}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", MC_SCENARIOS)
def test_small_monte_carlo_holds_its_figures(small_monte_carlo: dict[str, MonteCarloResult],
                                             scenario: str) -> None:
    res = small_monte_carlo[scenario]
    for summary in res.summaries:
        pos, rot, nees = MC_PINNED[(scenario, summary.mode)]
        assert summary.diverged == 0, (scenario, summary.mode)
        assert summary.median_pos_err_mm <= pos, (scenario, summary.mode,
                                                  summary.median_pos_err_mm)
        assert summary.median_rot_err_deg <= rot, (scenario, summary.mode,
                                                   summary.median_rot_err_deg)
        assert summary.mean_nees <= nees, (scenario, summary.mode, summary.mean_nees)


def first_second_after_contact(path: Path, mode: Mode,
                               config: EkfConfig | None = None) -> tuple[float, float]:
    """From a perfect start (the initial estimate is the first ground truth): the largest
    position (mm) and rotation (deg) error against the truth during the second after the first
    estimate with a contact."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", path))
    truth0 = reader.first(find_key(keys, "ground_truth", path))
    assert isinstance(scene, SceneInit) and isinstance(truth0, GroundTruth)
    scene = msgspec.structs.replace(scene, X_PO_init=truth0.X_PO)
    hand, obj = load_models(scene)
    f = GraspEKF(hand, obj, scene, mode, config)
    t_contact = None
    worst_pos = worst_rot = 0.0
    for rec in reader.messages(keys=[find_key(keys, "hand/joint_state", path),
                                     find_key(keys, "ground_truth", path)]):
        msg = rec.message
        if isinstance(msg, JointState):
            est = f.step(msg)
            if t_contact is None and est is not None and est.contacts:
                t_contact = msg.stamp_ns
            continue
        if t_contact is None or f.state is None or not isinstance(msg, GroundTruth):
            continue
        if msg.stamp_ns > t_contact + 1_000_000_000:
            break
        pos, rot = fr.pose_error(msg.X_PO.matrix(), f.state.X_PO)
        worst_pos, worst_rot = max(worst_pos, pos * 1e3), max(worst_rot, np.degrees(rot))
    assert t_contact is not None, f"{path.name}: no contact"
    return worst_pos, worst_rot


# scenario -> (mm, deg) pinned, for joints and joints+torque alike
PERFECT_START_PINNED: dict[str, tuple[float, float]] = {
    name: (1.3 * pos, 1.3 * rot) for name, (pos, rot) in {
        "brush": (3.8, 10.9), "ketchup": (10.2, 7.2), "pen": (3.4, 27.7), "shampoo": (4.9, 4.8),
        "water": (3.4, 6.7)}.items()}  # the worse of the two modes, 2026-12-22 (period 0.7 s)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(PERFECT_START_PINNED))
def test_a_perfect_start_stays_near_the_truth_when_the_grasp_closes(scenario: str) -> None:
    pos_max, rot_max = PERFECT_START_PINNED[scenario]
    for mode in (Mode.JOINTS, Mode.JOINTS_TORQUE):
        pos, rot = first_second_after_contact(RECORDINGS / f"{scenario}.mcap", mode)
        assert pos <= pos_max and rot <= rot_max, (scenario, mode.value, pos, rot)


def test_torque_stage_invents_few_contacts_at_the_true_state() -> None:
    """At the true state of the shipped ketchup run, the pseudo-inverse over all candidates
    accepted two false torque contacts per sample; the kinematic contacts explaining the torques
    first leave almost none."""
    audit = audit_torque_contacts(RECORDINGS / "ketchup.mcap")
    assert audit.samples > 1000
    assert audit.false_per_sample <= 0.01, audit
    joint = audit_torque_contacts(RECORDINGS / "ketchup.mcap",
                                  EkfConfig(torque_kinematic_first=False))
    assert joint.false_per_sample > 1.0, joint  # the failure this guards against is real


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["ketchup", "brush", "water", "shampoo", "pen"])
def test_undisturbed_runs_are_never_lost(scenario: str) -> None:
    """The health state stays out of ``lost`` on every undisturbed shipped run and mode."""
    path = RECORDINGS / f"{scenario}.mcap"
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", path))
    assert isinstance(scene, SceneInit)
    hand, obj = load_models(scene)
    for mode in (Mode.JOINTS, Mode.JOINTS_TORQUE):
        f = GraspEKF(hand, obj, scene, mode, contact_messages=False)
        states = set()
        for rec in reader.messages(keys=[find_key(keys, "hand/joint_state", path)]):
            assert isinstance(rec.message, JointState)
            est = f.step(rec.message)
            if est is not None:
                states.add(est.health)
        assert "lost" not in states, (scenario, mode.value, states)
        assert "ok" in states


def _iterate(path: Path, seconds: float, config: EkfConfig) -> GraspEKF:
    """``joints+torque`` over the first ``seconds`` of ``path``; the filter, for its stats."""
    reader = RecordingReader(path)
    keys = [c.key for c in reader.channels()]
    scene = reader.first(find_key(keys, "scene/init", path))
    assert isinstance(scene, SceneInit)
    hand, obj = load_models(scene)
    f = GraspEKF(hand, obj, scene, Mode.JOINTS_TORQUE, config, contact_messages=False)
    end = None
    for rec in reader.messages(keys=[find_key(keys, "hand/joint_state", path)]):
        assert isinstance(rec.message, JointState)
        end = end or rec.message.stamp_ns + round(seconds * 1e9)
        if rec.message.stamp_ns > end:
            break
        f.advance(rec.message)
    return f


def test_iterates_that_stop_shrinking_end_the_step() -> None:
    """At the shipped ketchup grasp's start the IEKF iterates cycle (the contact set flips):
    without the shrink check several steps run to the 10-iteration cap; with it (the default)
    they stop where the steps stop shrinking, and the error stays where it was. The default's
    guard also holds its own: at most two capped steps."""
    path = RECORDINGS / "ketchup.mcap"
    # With the contact noise per 0.2 s (the default until 2026-12-22) the cycles are frequent
    # there; with the default 0.7 s the contacts pull less and two steps cycle to the cap.
    cycles = EkfConfig(contact_noise_period_s=0.2)
    cycling = _iterate(path, 8.0, cycles.replace(iterate_shrink=None))
    guarded = _iterate(path, 8.0, cycles)
    assert cycling.stats.iterations_capped >= 5, cycling.stats
    assert guarded.stats.iterations_stalled >= 3, guarded.stats
    assert guarded.stats.iterations_capped <= 2, guarded.stats
    assert guarded.stats.iterations <= 0.5 * cycling.stats.iterations, (guarded.stats,
                                                                       cycling.stats)
    assert guarded.state is not None and cycling.state is not None
    moved_mm = 1e3 * fr.pose_error(guarded.state.X_PO, cycling.state.X_PO)[0]
    assert moved_mm < 3.0  # the arbitrary point of the cycle, not a different answer
    assert _iterate(path, 8.0, EkfConfig()).stats.iterations_capped <= 2
