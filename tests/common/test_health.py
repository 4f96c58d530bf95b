"""The innovation health signal (graspstate.common.estimation.health) on known NIS sequences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from graspstate.common.estimation.health import Health, HealthConfig, HealthMonitor

STEP_NS = 40_000_000  # 25 Hz fusion
ROWS = 9  # three contacts of three rows


def _feed(monitor: HealthMonitor, nis_per_step: np.ndarray, t0_ns: int = 0,
          gated: int = 0) -> list[Health]:
    states = []
    for k, nis in enumerate(nis_per_step):
        stamp = t0_ns + k * STEP_NS
        monitor.add(stamp, float(nis), ROWS, gated)
        states.append(monitor.report(stamp).state)
    return states


def test_consistent_innovations_are_ok() -> None:
    """NIS drawn from chi-square(rows), as a consistent filter gives: ok at the 99.9 % bound on
    nearly every window (1 s = 25 steps = 225 degrees of freedom)."""
    rng = np.random.default_rng(4)
    states = _feed(HealthMonitor(), chi2.rvs(ROWS, size=2500, random_state=rng))
    assert states.count(Health.OK) / len(states) > 0.99
    assert Health.LOST not in states


def test_inflated_innovations_degrade_then_recover() -> None:
    rng = np.random.default_rng(5)
    calm = chi2.rvs(ROWS, size=50, random_state=rng)
    monitor = HealthMonitor()
    _feed(monitor, calm)
    # innovations three times their predicted size (a slip, a wrong model): NIS x 9
    rough = _feed(monitor, 9.0 * chi2.rvs(ROWS, size=25, random_state=rng), t0_ns=50 * STEP_NS)
    first = rough.index(Health.DEGRADED)
    assert first * STEP_NS <= 500_000_000  # within half a second
    assert Health.LOST not in rough
    after = _feed(monitor, chi2.rvs(ROWS, size=50, random_state=rng), t0_ns=75 * STEP_NS)
    assert after[-1] is Health.OK  # the window has moved past the rough second


def test_gross_contradiction_is_lost_and_a_gated_penetration_degrades() -> None:
    monitor = HealthMonitor()
    states = _feed(monitor, np.full(5, 1000.0 * ROWS))
    assert states[-1] is Health.LOST
    report = monitor.report(4 * STEP_NS)
    assert report.nis_ratio > 10.0 * report.nis_bound
    gated = HealthMonitor()
    assert _feed(gated, np.full(3, float(ROWS)), gated=1)[-1] is Health.DEGRADED


def test_no_update_at_all_is_ok_not_lost() -> None:
    """Steps without contacts (no rows) carry no evidence either way."""
    monitor = HealthMonitor()
    for k in range(100):
        monitor.add(k * STEP_NS, 0.0, 0, 0)
    report = monitor.report(99 * STEP_NS)
    assert report.state is Health.OK and report.dof == 0 and report.nis_ratio == 0.0


def test_bad_configuration_names_the_field() -> None:
    with pytest.raises(ValueError, match="window_s"):
        HealthConfig(window_s=0.0)
    with pytest.raises(ValueError, match="p_degraded"):
        HealthConfig(p_degraded=1.5)
    with pytest.raises(ValueError, match="lost_factor"):
        HealthConfig(lost_factor=0.5)


def test_bound_is_the_chi_square_quantile() -> None:
    """Exact up to 64 degrees of freedom, Wilson-Hilferty beyond: within 0.1 % of scipy."""
    from graspstate.common.estimation.health import _bound

    for dof in (1, 3, 9, 64, 65, 100, 225, 1000, 5000):
        for p in (0.99, 0.999):
            exact = chi2.ppf(p, dof) / dof
            assert _bound(dof, p) == pytest.approx(exact, rel=1e-3), (dof, p)


def test_snapshot_is_shared_until_the_next_add_and_never_changes() -> None:
    """The history's snapshots of predicted steps share one copy; an add makes a new one and
    leaves the old one as it was."""
    h = HealthMonitor()
    h.add(1_000_000, 3.0, 3, 0)
    a = h.snapshot()
    assert h.snapshot() is a
    before = a.report(1_000_000)
    h.add(2_000_000, 300.0, 3, 1)
    h.add_features(2_000_000, 5, 2)
    b = h.snapshot()
    assert b is not a
    assert a.report(1_000_000) == before  # the old snapshot did not see the adds
    assert b.report(2_000_000).state != before.state
    assert b.report(2_000_000).features_gated == 2


def test_feature_counts_leave_the_window_without_new_sets() -> None:
    """A tag that goes out of view: the sets it gave leave the one-second window on time,
    though no later set arrives to push them out."""
    h = HealthMonitor(HealthConfig(window_s=1.0))
    for k in range(10):  # 10 Hz, 4 corners each, until t = 0.9 s
        h.add_features(k * 100_000_000, 4, 1)
    assert (h.report(900_000_000).features_fused, h.report(900_000_000).features_gated) == (40, 10)
    assert h.report(1_450_000_000).features_fused == 20  # the sets at 0.5-0.9 s
    assert h.report(1_450_000_000).features_gated == 5
    assert h.report(5_000_000_000).features_fused == 0
    assert h.report(900_000_000).features_fused == 40  # reports do not prune


def _steady_then(h: HealthMonitor, nis_per_row: float, t_jump_s: float, jump: float,
                 until_s: float) -> list[tuple[float, Health]]:
    """25 Hz fusion steps of 30 rows: ``nis_per_row`` per row, ``jump`` times it after
    ``t_jump_s``; the state after each step."""
    out = []
    for k in range(round(until_s * 25)):
        t = k / 25
        nis = nis_per_row * (jump if t >= t_jump_s else 1.0) * 30
        h.add(round(t * 1e9), nis, 30, 0)
        out.append((t, h.report(round(t * 1e9)).state))
    return out


def test_a_sudden_rise_of_the_innovations_is_a_change() -> None:
    """Steady holding at NIS 1e-4 per row (far below the chi-square bound), then x1000 (a slip
    against the fingers): degraded at once, though the window is still consistent; ok again a
    window later."""
    states = _steady_then(HealthMonitor(), 1e-4, 6.0, 1000.0, 9.0)
    assert all(s is Health.OK for t, s in states if t < 6.0)
    first = min(t for t, s in states if s is not Health.OK)
    assert 6.0 <= first < 6.05
    assert all(s is Health.DEGRADED for t, s in states if 6.0 <= t < 6.2)
    assert states[-1][1] is Health.OK  # the baseline holds the new level by then


def test_changes_below_the_floor_and_before_a_baseline_are_not() -> None:
    # x1000 from a baseline of 1e-7 per row: 1e-4 stays below the floor (innovations a
    # hundredth of their size are no evidence, whatever they were before)
    states = _steady_then(HealthMonitor(), 1e-7, 6.0, 1000.0, 8.0)
    assert all(s is Health.OK for _, s in states)
    # a rise before contacts have been fused for a whole baseline (a grasp closing)
    states = _steady_then(HealthMonitor(), 1e-4, 1.5, 1000.0, 2.2)
    assert all(s is Health.OK for _, s in states)
    # the same rise once the baseline exists
    h = HealthMonitor()
    states = _steady_then(h, 1e-4, 2.5, 1000.0, 2.6)
    assert states[-1][1] is Health.DEGRADED
    assert h.report(round(2.56e9)).change_ratio > 100


def test_a_pixel_update_after_a_quiet_spell_is_no_change() -> None:
    """Pixels sit near 1 NIS per row, contacts near 1e-4: a tag coming into view after 3 s of
    contacts is not a slip (the change test reads contact rows only)."""
    h = HealthMonitor()
    for k in range(600):  # 3 s of contacts at 200 Hz, 9 rows at 1e-4 each
        h.add(k * 5_000_000, 9e-4, 9, 0)
    h.add(3_000_000_000, 16.0, 16, 0, contacts=False)  # one tag, 4 corners
    assert h.report(3_000_000_000).state is Health.OK
    for k in range(1, 11):  # then 50 ms of contacts x1000: a change
        h.add(3_000_000_000 + k * 5_000_000, 9e-1, 9, 0)
    assert h.report(3_050_000_000).state is Health.DEGRADED
