"""`graspstate eval --plots DIR`: Monte Carlo error bands and single-run error lines as PNGs.

On the first 2 s of the shipped pen recording (the grasp and the first motion: errors change
over time); the PNGs are decoded and checked for size and for the modes' colours, and the
figure's lines for the bands computed straight from the runs' series with numpy.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from graspstate.common.estimation.estimator import Mode
from graspstate.common.monte_carlo import monte_carlo
from tests.conftest import REPO

PEN = REPO / "recordings" / "pen.mcap"
# matplotlib's tab10 colours of the modes (plots.MODE_COLOURS), as RGB bytes
RGB = {"rigid": (127, 127, 127), "joints": (31, 119, 180), "joints+torque": (255, 127, 14)}


def _eval(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "graspstate.cli", "eval", str(PEN),
                           "--duration", "2", *args],
                          capture_output=True, text=True, timeout=timeout)


def _check_png(path: Path, modes: tuple[str, ...]) -> None:
    import matplotlib.image as mpimg

    from graspstate.cli.plots import DPI, FIG_SIZE_IN

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.shape[:2] == (round(FIG_SIZE_IN[1] * DPI), round(FIG_SIZE_IN[0] * DPI))
    rgb = np.round(img[..., :3] * 255).astype(int)
    assert rgb.std() > 10  # not blank
    for mode in modes:  # every mode drew its median line in its colour
        hits = np.all(np.abs(rgb - np.array(RGB[mode])) <= 6, axis=-1).sum()
        assert hits > 200, (mode, hits)


def test_monte_carlo_plots_one_png_per_recording(tmp_path: Path) -> None:
    out = _eval("--monte-carlo", "3", "--jobs", "2", "--plots", str(tmp_path / "figs"), "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    png = tmp_path / "figs" / "pen_mc.png"
    assert report["plots"] == [str(png)]
    # the JSON keeps the summary fields, not the errors over time
    [rec] = report["recordings"]
    assert rec["results"][0]["mc_runs"] == 3 and "series" not in rec["results"][0]
    assert len(out.stdout) < 5000
    _check_png(png, ("rigid", "joints", "joints+torque"))


def test_single_run_plots_and_human_output(tmp_path: Path) -> None:
    out = _eval("--modes", "rigid,joints", "--plots", str(tmp_path))
    assert out.returncode == 0, out.stderr
    png = tmp_path / "pen_errors.png"
    assert f"plot: {png}" in out.stdout
    _check_png(png, ("rigid", "joints"))


def test_figure_draws_the_numpy_quantiles_of_the_runs() -> None:
    """The median and band-edge lines of the figure are np.quantile over the runs' series."""
    from graspstate.cli.plots import mc_figure

    modes = (Mode.RIGID, Mode.JOINTS)
    [res] = monte_carlo([PEN], modes, 4, seed=1, duration_s=2.0, jobs=1)
    bands = res.bands()
    fig = mc_figure(bands, "test")
    ax_p, ax_r = fig.axes
    for j, mode in enumerate(m.value for m in modes):
        pos = np.stack([run.results[j].series.pos_err_mm for run in res.runs]).astype(float)
        rot = np.stack([run.results[j].series.rot_err_deg for run in res.runs]).astype(float)
        t = res.runs[0].results[j].series.t_s
        assert len(t) > 190 and t[0] == pytest.approx(0.0, abs=0.01)
        assert np.ptp(np.median(pos, axis=0)) > 0.5  # the errors do change over time
        for ax, series in ((ax_p, pos), (ax_r, rot)):
            lines = [ln for ln in ax.lines if ln.get_color() == ax.lines[3 * j].get_color()]
            assert [ln.get_label() for ln in lines][-1] == f"{mode} (median, 5-95 %, N=4)"
            lo, hi, med = (np.asarray(ln.get_ydata(), dtype=float) for ln in lines)
            np.testing.assert_allclose(np.asarray(lines[2].get_xdata(), dtype=float), t)
            np.testing.assert_allclose(med, np.quantile(series, 0.5, axis=0), rtol=1e-9)
            np.testing.assert_allclose(lo, np.quantile(series, 0.05, axis=0), rtol=1e-9)
            np.testing.assert_allclose(hi, np.quantile(series, 0.95, axis=0), rtol=1e-9)
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_missing_matplotlib_fails_early_in_one_line(tmp_path: Path) -> None:
    code = ("import sys; sys.modules['matplotlib'] = None; from graspstate.cli import main; "
            f"sys.exit(main(['eval', {str(PEN)!r}, '--monte-carlo', '50', "
            f"'--plots', {str(tmp_path)!r}]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "Traceback" not in out.stderr
    assert "matplotlib" in out.stderr and "pip install 'graspstate[plots]'" in out.stderr
    assert list(tmp_path.iterdir()) == [] and out.stdout == ""


def test_plots_into_a_file_is_refused(tmp_path: Path) -> None:
    not_dir = tmp_path / "file.png"
    not_dir.write_bytes(b"")
    out = _eval("--plots", str(not_dir))
    assert out.returncode == 2 and "not a directory" in out.stderr
