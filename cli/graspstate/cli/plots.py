"""Error-over-time figures of ``graspstate eval --plots DIR`` and ``graspstate demo`` (matplotlib).

Two stacked panels, position error (mm) and rotation error (deg) against time (s since the
recording's start), one colour per mode:

- :func:`save_mc_plot`: a Monte Carlo result, per mode the median over the runs as a line and
  the 5-95 % band shaded (:func:`graspstate.common.monte_carlo.error_bands`), written as
  ``DIR/<recording stem>_mc.png``;
- :func:`save_run_plot`: one run of every mode, one line each, ``DIR/<recording stem>_errors.png``.

matplotlib (the ``plots`` extra) is imported only inside these functions, with the Agg backend;
:func:`require_matplotlib` fails early with the CLI's one-line message when it is missing.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from graspstate.cli import EXTRA_OF, MissingExtraError
from graspstate.common.evaluation import ModeResult, RecordingResult
from graspstate.common.monte_carlo import ErrorBands, MonteCarloResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FIG_SIZE_IN = (8.0, 6.0)
DPI = 100  # FIG_SIZE_IN * DPI = 800 x 600 pixels
MODE_COLOURS = {"rigid": "tab:gray", "joints": "tab:blue", "joints+torque": "tab:orange",
                "joints+vision": "tab:green", "joints+torque+vision": "tab:red"}
_SPARE_COLOURS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def require_matplotlib(command: str = "graspstate eval --plots") -> None:
    """:class:`~graspstate.cli.MissingExtraError` naming the ``plots`` extra if matplotlib is
    not installed."""
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError as exc:
        raise MissingExtraError(f"{command}: needs `matplotlib`, which is not installed "
                                f"(pip install 'graspstate[{EXTRA_OF['matplotlib']}]')") from exc


def _pyplot() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(modes: Sequence[str]) -> Iterator[str]:
    spare = itertools.cycle(_SPARE_COLOURS)
    for m in modes:
        yield MODE_COLOURS.get(m) or next(spare)


def _axes(title: str) -> tuple[Figure, Axes, Axes]:
    fig, (ax_p, ax_r) = _pyplot().subplots(2, 1, figsize=FIG_SIZE_IN, sharex=True)
    ax_p.set_ylabel("position error [mm]")
    ax_r.set_ylabel("rotation error [deg]")
    ax_r.set_xlabel("time [s]")
    ax_p.set_title(title)
    return fig, ax_p, ax_r


def _finish(fig: Figure, ax_p: Axes, ax_r: Axes) -> None:
    for ax in (ax_p, ax_r):
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
    ax_p.legend(loc="best", fontsize="small", framealpha=0.9)
    fig.tight_layout()


def mc_figure(bands: Sequence[ErrorBands], title: str) -> Figure:
    """The Monte Carlo figure: per mode a median line and a shaded 5-95 % band."""
    fig, ax_p, ax_r = _axes(title)
    for b, colour in zip(bands, _colours([b.mode for b in bands]), strict=True):
        label = f"{b.mode} (median, 5-95 %, N={b.runs})"
        for ax, med, lo, hi in ((ax_p, b.pos_median_mm, b.pos_p05_mm, b.pos_p95_mm),
                                (ax_r, b.rot_median_deg, b.rot_p05_deg, b.rot_p95_deg)):
            ax.fill_between(b.t_s, lo, hi, color=colour, alpha=0.15, lw=0)
            for edge in (lo, hi):  # thin edges: overlapping bands stay apart
                ax.plot(b.t_s, edge, color=colour, lw=0.6, alpha=0.6)
            ax.plot(b.t_s, med, color=colour, lw=1.8, label=label)
    _finish(fig, ax_p, ax_r)
    return fig


def run_figure(results: Sequence[ModeResult], title: str) -> Figure:
    """The single-run figure: one error line per mode (modes without a series are left out)."""
    fig, ax_p, ax_r = _axes(title)
    for r, colour in zip(results, _colours([r.mode for r in results]), strict=True):
        if len(r.series):
            ax_p.plot(r.series.t_s, r.series.pos_err_mm, color=colour, lw=1.5, label=r.mode)
            ax_r.plot(r.series.t_s, r.series.rot_err_deg, color=colour, lw=1.5, label=r.mode)
    _finish(fig, ax_p, ax_r)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return path


def save_mc_plot(result: MonteCarloResult, folder: Path) -> Path:
    """Write ``folder/<recording stem>_mc.png`` for one recording's Monte Carlo; its path."""
    rec = Path(result.recording)
    n = result.summaries[0].mc_runs if result.summaries else len(result.runs)
    title = (f"{rec.name} ({result.scenario}): error over time, {n} Monte Carlo runs, "
             f"median and 5-95 %")
    return _save(mc_figure(result.bands(), title), folder / f"{rec.stem}_mc.png")


def save_run_plot(result: RecordingResult, folder: Path, title: str | None = None) -> Path:
    """Write ``folder/<recording stem>_errors.png`` for one run of every mode; its path."""
    rec = Path(result.recording)
    title = title or f"{rec.name} ({result.scenario}): error over time"
    return _save(run_figure(result.results, title), folder / f"{rec.stem}_errors.png")
