"""Monte Carlo evaluation: many initial estimates per recording, statistics per mode.

A recording's :class:`~graspstate.common.messages.SceneInit` states the initial estimate and its
standard deviations (what a vision system before the grasp would give). :func:`draw_initial_poses`
draws ``N`` initial estimates from that distribution, in the EKF's error convention
(``X = retract(X_PO_init, delta)``, ``delta ~ N(0, diag(sigma_pos^2 I3, sigma_rot^2 I3))``, see
:mod:`graspstate.common.frames`); each draw runs through every mode
(:func:`~graspstate.common.evaluation.evaluate_recording`), in worker processes. Draw ``k`` of a
recording depends only on ``(seed, k)``, so results do not depend on the number of workers.

:func:`summarize` reduces the runs of one mode (units: mm, deg):

- median and 95th percentile of the terminal position and rotation errors, and their RMS over
  runs and time (``rms_*``: the root of the mean of the per-run mean squares);
- ``converged_share``: runs that end closer than they started, in position and in rotation;
- ``diverged``: runs whose terminal error exceeds twice the initial error plus 20 mm, or 30 deg;
  ``diverged_tilt`` the same with the tilt of z_O in place of the rotation (an object's roll
  about its symmetry axis, which no contact sees, left out);
- ``mean_nees``: the mean over runs of each run's time-averaged NEES of the 6-D pose error, with
  ``nees_band`` the two-sided 95 % band of a mean of ``N`` chi-square(6) values
  (``chi2(6N)/N`` quantiles): a consistent filter lands inside it 95 % of the time;
- ``coverage_95``: the share of (run, ground-truth stamp) samples whose truth lies inside the
  estimate's 95 % ellipsoid (consistent: 0.95).

:func:`error_bands` reduces the same runs over time: every run keeps its errors at the
ground-truth stamps (:class:`~graspstate.common.evaluation.ErrorSeries`), and at each stamp the
bands are the median and the 5 % and 95 % quantiles over the runs (``numpy.quantile``, linear
interpolation), for the error-over-time plots of ``graspstate eval --monte-carlo N --plots DIR``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from graspstate.common import frames as fr
from graspstate.common.estimation.config import EkfConfig
from graspstate.common.estimation.estimator import Mode
from graspstate.common.evaluation import (
    ErrorSeries,
    ModeResult,
    RecordingResult,
    evaluate_recording,
    json_value,
)
from graspstate.common.messages import SceneInit
from graspstate.common.progress import Progress
from graspstate.common.recording import read_scene_init
from graspstate.common.vision.feature_config import FeatureConfigs

F64 = NDArray[np.float64]
F32 = NDArray[np.float32]

DIVERGED_FACTOR = 2.0
DIVERGED_EXTRA_MM = 20.0
DIVERGED_ROT_DEG = 30.0


def draw_initial_poses(scene: SceneInit, n: int, seed: int) -> list[F64]:
    """``n`` initial estimates (4, 4) around ``scene.X_PO_init`` with its stated deviations;
    draw ``k`` uses the generator seeded by ``(seed, k)``."""
    X0 = scene.X_PO_init.matrix()
    sigma = np.array([scene.sigma_pos_m] * 3 + [scene.sigma_rot_rad] * 3)
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        out.append(fr.retract(X0, sigma * rng.standard_normal(6)))
    return out


def nees_band(runs: int, dof: int = 6, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` band of the mean of ``runs`` chi-square(``dof``) values."""
    lo, hi = chi2.ppf([(1 - level) / 2, (1 + level) / 2], dof * runs)
    return float(lo / runs), float(hi / runs)


@dataclass(frozen=True, slots=True)
class MonteCarloSummary:
    """Statistics of one mode over the Monte Carlo runs of one recording (mm, deg)."""

    mode: str
    mc_runs: int
    median_pos_err_mm: float
    p95_pos_err_mm: float
    median_rot_err_deg: float
    p95_rot_err_deg: float
    rms_pos_err_mm: float
    rms_rot_err_deg: float
    median_tilt_err_deg: float
    converged_share: float
    diverged: int
    diverged_tilt: int  # the same with the tilt of z_O instead of the whole rotation
    mean_nees: float
    nees_band: tuple[float, float]
    coverage_95: float

    def to_json(self) -> dict[str, Any]:
        return {k: json_value(v) for k, v in asdict(self).items()}


def is_diverged(r: ModeResult, *, tilt: bool = False) -> bool:
    """Terminal error above twice the initial one plus 20 mm, or above 30 deg; ``tilt``: the
    tilt of z_O instead of the whole rotation (the roll about an object's symmetry axis, which
    no contact sees, does not count)."""
    rot = r.terminal_tilt_err_deg if tilt else r.terminal_rot_err_deg
    return bool(r.terminal_pos_err_mm > DIVERGED_FACTOR * r.initial_pos_err_mm + DIVERGED_EXTRA_MM
                or rot > DIVERGED_ROT_DEG)


def summarize(runs: Sequence[ModeResult]) -> MonteCarloSummary:
    """The statistics of one mode's runs (see the module docstring). ``ValueError`` if empty."""
    if not runs:
        raise ValueError("no Monte Carlo runs to summarize")
    pos = np.array([r.terminal_pos_err_mm for r in runs])
    rot = np.array([r.terminal_rot_err_deg for r in runs])
    converged = [r.terminal_pos_err_mm < r.initial_pos_err_mm
                 and r.terminal_rot_err_deg < r.initial_rot_err_deg for r in runs]
    nees = np.array([r.mean_nees for r in runs])
    return MonteCarloSummary(
        mode=runs[0].mode, mc_runs=len(runs),
        median_pos_err_mm=float(np.median(pos)), p95_pos_err_mm=float(np.percentile(pos, 95)),
        median_rot_err_deg=float(np.median(rot)), p95_rot_err_deg=float(np.percentile(rot, 95)),
        rms_pos_err_mm=float(np.sqrt(np.mean([r.rms_pos_err_mm**2 for r in runs]))),
        rms_rot_err_deg=float(np.sqrt(np.mean([r.rms_rot_err_deg**2 for r in runs]))),
        median_tilt_err_deg=float(np.median([r.terminal_tilt_err_deg for r in runs])),
        converged_share=float(np.mean(converged)),
        diverged=sum(is_diverged(r) for r in runs),
        diverged_tilt=sum(is_diverged(r, tilt=True) for r in runs),
        mean_nees=float(np.mean(nees)), nees_band=nees_band(len(runs)),
        coverage_95=float(np.mean([r.coverage_95 for r in runs])))


BAND_QUANTILES = (0.05, 0.5, 0.95)


@dataclass(frozen=True, slots=True, eq=False)
class ErrorBands:
    """One mode's errors over time across Monte Carlo runs: at each time ``t_s`` (k,) (seconds
    since the recording's start), the median and the 5 % and 95 % quantiles over the runs of the
    position error (mm) and the rotation error (deg), each (k,). ``runs``: the runs combined;
    ``count`` (k,): the runs with a sample at each time (all of them unless runs were scored
    from different stamps, e.g. of different lengths)."""

    mode: str
    runs: int
    t_s: F64
    pos_median_mm: F64
    pos_p05_mm: F64
    pos_p95_mm: F64
    rot_median_deg: F64
    rot_p05_deg: F64
    rot_p95_deg: F64
    count: NDArray[np.int64]


def _aligned(series: Sequence[ErrorSeries]) -> tuple[F64, F64, F64]:
    """The union of the series' times (k,) and their position and rotation errors on it,
    (runs, k) each, NaN where a run has no sample."""
    if all(np.array_equal(s.t_s, series[0].t_s) for s in series):  # the usual case: one grid
        return (np.asarray(series[0].t_s, dtype=np.float64),
                np.stack([s.pos_err_mm for s in series]).astype(np.float64),
                np.stack([s.rot_err_deg for s in series]).astype(np.float64))
    t: F64 = np.unique(np.concatenate([s.t_s for s in series])).astype(np.float64)
    pos: F64 = np.full((len(series), len(t)), np.nan)
    rot: F64 = np.full((len(series), len(t)), np.nan)
    for i, s in enumerate(series):
        idx = np.searchsorted(t, s.t_s)
        pos[i, idx], rot[i, idx] = s.pos_err_mm, s.rot_err_deg
    return t, pos, rot


def error_bands(runs: Sequence[ModeResult]) -> ErrorBands:
    """Median and 5-95 % quantile bands over time of one mode's runs (see :class:`ErrorBands`).
    ``ValueError`` if there are no runs, they mix modes, or none has a scored sample."""
    if not runs:
        raise ValueError("no Monte Carlo runs to make error bands of")
    if len({r.mode for r in runs}) != 1:
        raise ValueError(f"error bands of one mode, got {sorted({r.mode for r in runs})}")
    series = [r.series for r in runs if len(r.series)]
    if not series:
        raise ValueError(f"{runs[0].mode}: no run has errors over time to make bands of")
    t, pos, rot = _aligned(series)
    with warnings.catch_warnings():  # a time no run has a finite error at: NaN, no warning
        warnings.simplefilter("ignore", RuntimeWarning)
        qp = np.nanquantile(pos, BAND_QUANTILES, axis=0)
        qr = np.nanquantile(rot, BAND_QUANTILES, axis=0)
    return ErrorBands(mode=runs[0].mode, runs=len(runs), t_s=t,
                      pos_median_mm=qp[1], pos_p05_mm=qp[0], pos_p95_mm=qp[2],
                      rot_median_deg=qr[1], rot_p05_deg=qr[0], rot_p95_deg=qr[2],
                      count=np.sum(np.isfinite(pos), axis=0).astype(np.int64))


@dataclass(frozen=True, slots=True)
class MonteCarloResult:
    """One recording's Monte Carlo: the summary per mode and every run (draw order)."""

    recording: str
    scenario: str
    duration_s: float
    summaries: tuple[MonteCarloSummary, ...]
    runs: tuple[RecordingResult, ...]

    def to_json(self) -> dict[str, Any]:
        return {"recording": self.recording, "scenario": self.scenario,
                "results": [s.to_json() for s in self.summaries]}

    def bands(self) -> tuple[ErrorBands, ...]:
        """The error bands over time of every mode (the order of ``summaries``); a mode no run
        scored a sample of (no ground truth after the first estimate) is left out."""
        per_mode = [[run.results[j] for run in self.runs] for j in range(len(self.summaries))]
        return tuple(error_bands(runs) for runs in per_mode if any(len(r.series) for r in runs))


def _one_run(path: Path, modes: tuple[Mode, ...], config: EkfConfig | None,
             duration_s: float | None, X_PO_init: F64, vision_latency_ms: float | None,
             features: FeatureConfigs | None) -> RecordingResult:
    return evaluate_recording(path, modes, config, duration_s=duration_s, X_PO_init=X_PO_init,
                              vision_latency_ms=vision_latency_ms, features=features)


def monte_carlo(paths: Sequence[Path], modes: tuple[Mode, ...], n: int, *, seed: int = 0,
                config: EkfConfig | None = None, duration_s: float | None = None,
                jobs: int | None = None, progress: bool = True,
                vision_latency_ms: float | None = None,
                features: FeatureConfigs | None = None) -> list[MonteCarloResult]:
    """``n`` draws per recording through every mode, on ``jobs`` processes (default: one per
    core); one :class:`MonteCarloResult` per recording, in the order given. ``progress``: show
    the runs done on stderr (:mod:`graspstate.common.progress`); ``features``: the feature
    sources' parameters (default: theirs)."""
    if n < 1:
        raise ValueError(f"the number of Monte Carlo runs is {n}, expected >= 1")
    draws = {Path(p): draw_initial_poses(read_scene_init(Path(p)), n, seed) for p in paths}
    tasks = [(p, X) for p, Xs in draws.items() for X in Xs]
    workers = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    with Progress("Monte Carlo", total=len(tasks), enabled=progress) as bar:
        if workers == 1:
            results = []
            for p, X in tasks:
                results.append(_one_run(p, modes, config, duration_s, X, vision_latency_ms,
                                        features))
                bar.advance(detail=p.name)
        else:
            with ProcessPoolExecutor(workers) as pool:
                futures = {pool.submit(_one_run, p, modes, config, duration_s, X,
                                       vision_latency_ms, features): p for p, X in tasks}
                for done in as_completed(futures):
                    bar.advance(detail=futures[done].name)
                results = [f.result() for f in futures]  # in submission order
    out = []
    for i, path in enumerate(draws):
        runs = tuple(results[i * n:(i + 1) * n])
        summaries = tuple(summarize([run.results[j] for run in runs]) for j in range(len(modes)))
        out.append(MonteCarloResult(str(path), runs[0].scenario, runs[0].duration_s, summaries,
                                    runs))
    return out
