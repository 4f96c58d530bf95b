"""The estimate's health: are the measurements still what the filter expects?

Each fusion step reports, per contact it fused, the normalised innovation squared (NIS) and the
number of rows. :class:`HealthMonitor` keeps the last ``window_s`` seconds of them and compares
their sum with the chi-square distribution of that many degrees of freedom (a consistent filter's
summed NIS is chi-square(dof)):

- ``ok``: the summed NIS is below the ``p_degraded`` quantile;
- ``degraded``: above it (innovations larger than the covariance explains: a slip, a wrong
  contact, a model error), or contacts were gated out in the window;
- ``lost``: above ``lost_factor`` times that quantile (the measurements contradict the estimate
  grossly: re-localise).

Having no contact is not evidence by itself: with joint positions alone an estimate often sits
just clear of every finger while the object is held (no link penetrates, nothing to correct),
and an earlier rule "no contact for a second after the first touch = lost" fired on 11 of 14
undisturbed tuning runs in ``joints`` mode. The flag ``no_contacts`` of each estimate says it.

The chi-square test has little power in steady holding: the contact noise covers persistent
model errors (shape, link lengths, compliance) that the step-to-step innovations do not show, so
the window's NIS per degree of freedom sits at 1e-5 to 1e-2 instead of 1. A second test looks
for a change instead: ``degraded`` also when the last ``change_window_s`` seconds' NIS per degree
of freedom is more than ``change_factor`` times that of the ``baseline_s`` seconds before
them and above ``change_floor`` (the flag then stays for ``window_s``; the test starts once
contacts have been fused for both windows, so a closing grasp is not a change): a slip that
moves the object against the fingers raises it by 10^3 to 10^4, to about 0.1. Both were chosen
on the 14 undisturbed tuning runs: the largest ratio in joints+torque is 40; in joints four runs
exceed 100 (up to 10^6), each with a recent NIS per dof of at most 3.3e-4 (a baseline near 0),
30 times below the floor. A slip along a bottle's own axis, which the contacts do not see,
raises the ratio by about 35 to 4e-4 and goes unnoticed (docs/results.md, Health and slip).

A controller can act on it: trust the pose (ok), slow down or re-grasp (degraded), stop and
re-localise (lost). ``nis_ratio`` is the summed NIS over its degrees of freedom (1 when
consistent) and ``nis_bound`` the ratio at which ``degraded`` starts.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache

# scipy.special, not scipy.stats: the same quantiles (chi2.ppf(p, k) = 2 gammaincinv(k/2, p),
# norm.ppf = ndtri) without scipy.stats' import, 0.5 s of every service's start
from scipy.special import gammaincinv, ndtri


class Health(enum.Enum):
    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class HealthConfig:
    window_s: float = 1.0
    p_degraded: float = 0.999  # chi-square quantile above which the window is inconsistent
    lost_factor: float = 10.0
    change_factor: float = 100.0  # recent NIS per dof over the baseline's: a change (a slip)
    change_window_s: float = 0.25
    baseline_s: float = 2.0
    change_floor: float = 0.01  # and the recent NIS per dof at least this (1 = consistent)

    def __post_init__(self) -> None:
        for name in ("change_factor", "change_window_s", "baseline_s", "change_floor"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"HealthConfig.{name} is {getattr(self, name)}, expected > 0")
        if not self.window_s > 0.0:
            raise ValueError(f"HealthConfig.window_s is {self.window_s}, expected > 0")
        if not 0.5 < self.p_degraded < 1.0:
            raise ValueError(f"HealthConfig.p_degraded is {self.p_degraded}, expected in "
                             "(0.5, 1)")
        if not self.lost_factor > 1.0:
            raise ValueError(f"HealthConfig.lost_factor is {self.lost_factor}, expected > 1")


@dataclass(frozen=True, slots=True)
class HealthReport:
    state: Health
    nis_ratio: float  # summed NIS / dof over the window (1 = consistent; 0 without updates)
    nis_bound: float  # the ratio at which ``degraded`` starts
    dof: int  # rows fused in the window
    features_fused: int = 0  # visual features fused in the window
    features_gated: int = 0  # and left out by the gate (wrong matches, or a wrong estimate)
    change_ratio: float = 0.0  # the change test's ratio at the last fusion step (0: no baseline)
    feature_sets_total: int = 0  # feature sets fused since the run began


_EXACT_DOF = 64  # up to this many degrees of freedom the quantile is scipy's, cached


@lru_cache(maxsize=256)
def _exact_bound(dof: int, p: float) -> float:
    return 2.0 * float(gammaincinv(0.5 * dof, p)) / dof


@lru_cache(maxsize=16)
def _normal_quantile(p: float) -> float:
    return float(ndtri(p))


def _bound(dof: int, p: float) -> float:
    """The ``p`` quantile of chi-square(``dof``) over ``dof``. Above 64 degrees of freedom by
    Wilson and Hilferty's cube-root normal approximation (relative error below 0.1 % there at
    p = 0.999; scipy's ppf costs ~0.3 ms, and a window's dof changes at nearly every step)."""
    if dof <= _EXACT_DOF:
        return _exact_bound(dof, p)
    a = 2.0 / (9.0 * dof)
    return (1.0 - a + _normal_quantile(p) * math.sqrt(a)) ** 3


class HealthMonitor:
    """Sliding-window innovation statistics of one filter run (stamps in ns)."""

    def __init__(self, config: HealthConfig | None = None) -> None:
        self.config = config or HealthConfig()
        self._window: deque[tuple[int, float, int, int]] = deque()  # stamp, nis, dof, gated
        self._nis = 0.0
        self._dof = 0
        self._gated = 0
        self._features: deque[tuple[int, int, int]] = deque()  # stamp, fused, gated
        self._features_fused = 0
        self._features_gated = 0
        self._sets_total = 0
        self._snapshot: HealthMonitor | None = None  # the copy :meth:`snapshot` hands out
        self._change = _ChangeTest(self.config)

    def add_features(self, stamp_ns: int, fused: int, gated: int) -> None:
        """One feature set: how many features were fused and how many gated. Counted in the
        report, not in the state: a gated wrong match is the gate doing its work."""
        self._snapshot = None
        self._features.append((stamp_ns, fused, gated))
        self._sets_total += fused > 0
        self._features_fused += fused
        self._features_gated += gated
        horizon = stamp_ns - round(self.config.window_s * 1e9)
        while self._features and self._features[0][0] <= horizon:
            _, f, g = self._features.popleft()
            self._features_fused -= f
            self._features_gated -= g

    def add(self, stamp_ns: int, nis_sum: float, dof: int, gated: int, *,
            contacts: bool = True) -> None:
        """One update: the summed NIS of its fused rows, their number, and how many
        penetrating contacts the gate left out. ``contacts`` False for a pixel update: it
        counts in the window but not in the change test (pixels sit near 1 per row, contacts
        near 1e-4: a tag coming into view would look like a change)."""
        self._snapshot = None
        if contacts:
            self._change.add(stamp_ns, nis_sum, dof)
        self._window.append((stamp_ns, nis_sum, dof, gated))
        self._nis += nis_sum
        self._dof += dof
        self._gated += gated
        horizon = stamp_ns - round(self.config.window_s * 1e9)
        while self._window and self._window[0][0] <= horizon:
            _, n, d, g = self._window.popleft()
            self._nis -= n
            self._dof -= d
            self._gated -= g

    def copy(self) -> HealthMonitor:
        """An independent copy (same window, same sums): the estimator snapshots the monitor
        with every step, so that a rollback replays the health exactly."""
        out = HealthMonitor(self.config)
        out._window = deque(self._window)
        out._nis, out._dof, out._gated = self._nis, self._dof, self._gated
        out._features = deque(self._features)
        out._features_fused, out._features_gated = self._features_fused, self._features_gated
        out._change = self._change.copy()
        out._sets_total = self._sets_total
        return out

    def snapshot(self) -> HealthMonitor:
        """A copy for a history of snapshots: the same object until the next ``add`` (the
        predicted steps between two fusion steps add nothing, so their snapshots share one).
        It must not be added to; :meth:`copy` it to go on from it."""
        if self._snapshot is None:
            self._snapshot = self.copy()
        return self._snapshot

    def report(self, stamp_ns: int) -> HealthReport:
        """The health at ``stamp_ns`` (the newest step's stamp or later)."""
        cfg = self.config
        dof = self._dof
        ratio = max(self._nis, 0.0) / dof if dof else 0.0
        bound = _bound(dof, cfg.p_degraded) if dof else 0.0
        if dof and ratio > cfg.lost_factor * bound:
            state = Health.LOST
        elif (dof and ratio > bound) or self._gated > 0 or self._change.fired_within(
                stamp_ns, round(cfg.window_s * 1e9)):
            state = Health.DEGRADED
        else:
            state = Health.OK
        fused, gated = self._features_fused, self._features_gated
        horizon = stamp_ns - round(cfg.window_s * 1e9)
        if self._features and self._features[0][0] <= horizon:
            # no feature set since: the window has moved on without an add_features to prune it
            # (a tag out of view); counted without pruning, so shared snapshots stay valid
            fused = sum(f for t, f, _ in self._features if t > horizon)
            gated = sum(g for t, _, g in self._features if t > horizon)
        return HealthReport(state, ratio, bound, dof, fused, gated, self._change.ratio,
                            self._sets_total)


class _ChangeTest:
    """The NIS per degree of freedom of the last ``change_window_s`` against the ``baseline_s``
    before it (module docstring). Two windows of (stamp, nis, dof) with running sums."""

    def __init__(self, config: HealthConfig) -> None:
        self._recent_ns = round(config.change_window_s * 1e9)
        self._baseline_ns = round(config.baseline_s * 1e9)
        self._factor, self._floor = config.change_factor, config.change_floor
        self._recent: deque[tuple[int, float, int]] = deque()
        self._base: deque[tuple[int, float, int]] = deque()
        self._sums = [0.0, 0, 0.0, 0]  # recent nis, dof; baseline nis, dof
        self.ratio = 0.0
        self.fired_ns: int | None = None
        self._first_rows_ns: int | None = None

    def copy(self) -> _ChangeTest:
        out = object.__new__(_ChangeTest)
        out._recent_ns, out._baseline_ns = self._recent_ns, self._baseline_ns
        out._factor, out._floor = self._factor, self._floor
        out._recent, out._base = deque(self._recent), deque(self._base)
        out._sums = list(self._sums)
        out.ratio, out.fired_ns, out._first_rows_ns = self.ratio, self.fired_ns, self._first_rows_ns
        return out

    def add(self, stamp_ns: int, nis_sum: float, dof: int) -> None:
        s = self._sums
        if dof and self._first_rows_ns is None:
            self._first_rows_ns = stamp_ns
        self._recent.append((stamp_ns, nis_sum, dof))
        s[0] += nis_sum
        s[1] += dof
        while self._recent and self._recent[0][0] <= stamp_ns - self._recent_ns:
            item = self._recent.popleft()
            s[0] -= item[1]
            s[1] -= item[2]
            self._base.append(item)
            s[2] += item[1]
            s[3] += item[2]
        while self._base and self._base[0][0] <= stamp_ns - self._recent_ns - self._baseline_ns:
            _, n, d = self._base.popleft()
            s[2] -= n
            s[3] -= d
        # the baseline starts once contacts have been fused for a whole baseline (before, it
        # holds the approach and the first touches, and the closing grasp looks like a change)
        full = (self._first_rows_ns is not None
                and stamp_ns - self._first_rows_ns >= self._recent_ns + self._baseline_ns)
        if not (full and s[1] and s[3]):
            self.ratio = 0.0  # no full baseline yet, or no rows in either window
            return
        recent, base = max(s[0], 0.0) / s[1], max(s[2], 0.0) / s[3]
        self.ratio = recent / max(base, 1e-300)
        if self.ratio > self._factor and recent > self._floor:
            self.fired_ns = stamp_ns

    def fired_within(self, stamp_ns: int, hold_ns: int) -> bool:
        return self.fired_ns is not None and stamp_ns - self.fired_ns < hold_ns
