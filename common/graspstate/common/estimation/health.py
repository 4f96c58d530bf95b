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

from scipy.stats import chi2, norm


class Health(enum.Enum):
    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class HealthConfig:
    window_s: float = 1.0
    p_degraded: float = 0.999  # chi-square quantile above which the window is inconsistent
    lost_factor: float = 10.0

    def __post_init__(self) -> None:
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


_EXACT_DOF = 64  # up to this many degrees of freedom the quantile is scipy's, cached


@lru_cache(maxsize=256)
def _exact_bound(dof: int, p: float) -> float:
    return float(chi2.ppf(p, dof)) / dof


@lru_cache(maxsize=16)
def _normal_quantile(p: float) -> float:
    return float(norm.ppf(p))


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
        self._snapshot: HealthMonitor | None = None  # the copy :meth:`snapshot` hands out

    def add_features(self, stamp_ns: int, fused: int, gated: int) -> None:
        """One feature set: how many features were fused and how many gated. Counted in the
        report, not in the state: a gated wrong match is the gate doing its work."""
        self._snapshot = None
        self._features.append((stamp_ns, fused, gated))
        self._features_fused += fused
        self._features_gated += gated
        horizon = stamp_ns - round(self.config.window_s * 1e9)
        while self._features and self._features[0][0] <= horizon:
            _, f, g = self._features.popleft()
            self._features_fused -= f
            self._features_gated -= g

    def add(self, stamp_ns: int, nis_sum: float, dof: int, gated: int) -> None:
        """One fusion step: the summed NIS of the fused contacts, their rows, and how many
        penetrating contacts the gate left out."""
        self._snapshot = None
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
        elif (dof and ratio > bound) or self._gated > 0:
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
        return HealthReport(state, ratio, bound, dof, fused, gated)
