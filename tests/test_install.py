"""A real, fresh, non-editable install of the repository with no extras: the robot-PC set.

The dev venv has every extra installed and sees the checkout (editable install), so the rest
of the suite cannot notice a module that imports MuJoCo, OpenCV or matplotlib at import time, a
data file missing from the wheel, or a module that only works from the source tree. Here one
module-scoped fixture builds a new venv in a temporary folder (same base interpreter as the test
run) and runs ``pip install <repo>`` with no extras, then every test runs commands in that venv
from ``cwd="/"`` with no ``PYTHONPATH``, so nothing can resolve through the checkout. It checks:

- none of the heavy packages (mujoco, cv2, matplotlib, coacd) is installed;
- every module of the installed package imports, except those that need an extra (the MuJoCo
  simulator, the asset generators), and each comes from the venv's site-packages;
- ``graspstate models`` and ``graspstate eval`` work there (MuJoCo reported as absent);
- the model data (hand URDF, object folders) is found in site-packages;
- no generic top-level names (``common``, ``services``, ``cli``) are installed;
- the install size, printed beside the dev venv's for comparison (``pytest -s`` shows it).

Slow (a venv and a wheel build; pip's cache makes it tens of seconds, not minutes).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
PIP_TIMEOUT_S = 600
RUN_TIMEOUT_S = 300
# Packages only the extras bring (sim, vision, plots, dev): none may be in the robot set.
HEAVY_PACKAGES = ("mujoco", "cv2", "matplotlib", "coacd")
# Modules that need an extra by design: the MuJoCo simulator (sim) and the asset generators
# (dev: coacd, trimesh, manifold3d). A prefix covers the module and everything below it.
NEEDS_EXTRA = (
    "graspstate.services.sim",
    "graspstate.common.models.make_hand",
    "graspstate.common.models.make_objects",
    "graspstate.common.models.make_tripod",
    "graspstate.common.models.object_import",
    "graspstate.services.foxglove",
    "graspstate.cli.export",
)
MIN_MODULES = 40

# The first run of a fresh install (venv, wheel build, pip) counts against the first test.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(PIP_TIMEOUT_S + 2 * RUN_TIMEOUT_S)]

# Run in the robot venv: import every module of the installed package except those that need an
# extra (argv[1:]) and ``__main__`` modules (importing graspstate.cli.__main__ runs the CLI).
# Prints one JSON line: graspstate.__path__, {module: __file__}, {module: reason it failed}.
_IMPORT_ALL = r"""
import importlib, json, pkgutil, sys, traceback
import graspstate

needs_extra = tuple(sys.argv[1:])

def skipped(name):
    return (name.rpartition(".")[2] == "__main__"
            or any(name == p or name.startswith(p + ".") for p in needs_extra))

def reason(exc):
    # The exception and the chain of graspstate's own lines that led to it, e.g.
    # "ModuleNotFoundError: No module named 'cv2' (graspstate/a.py:3: import cv2)".
    chain = [f"{f.filename[f.filename.rindex('/graspstate/') + 1:]}:{f.lineno}: {f.line}"
             for f in traceback.extract_tb(exc.__traceback__) if "/graspstate/" in f.filename]
    return f"{type(exc).__name__}: {exc}" + (f" ({' -> '.join(chain)})" if chain else "")

imported, failures = {}, {}

def onerror(name):  # a package the walk could not import to descend into it
    if not skipped(name):
        failures.setdefault(name, reason(sys.exc_info()[1]))

for info in pkgutil.walk_packages(graspstate.__path__, "graspstate.", onerror=onerror):
    if skipped(info.name):
        continue
    try:
        module = importlib.import_module(info.name)
    except BaseException as exc:
        failures[info.name] = reason(exc)
    else:
        imported[info.name] = module.__file__
print(json.dumps({"path": list(graspstate.__path__), "imported": imported,
                  "failures": failures}))
"""


def _clean_env() -> dict[str, str]:
    """This process's environment without anything that could point Python at the checkout
    or at another environment."""
    drop = {"PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PIP_REQUIRE_VIRTUALENV"}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    return env


def _run(args: Sequence[str | Path], timeout: float = RUN_TIMEOUT_S
         ) -> subprocess.CompletedProcess[str]:
    """Run ``args`` from ``/`` with the clean environment; output captured as text."""
    return subprocess.run([str(a) for a in args], cwd="/", env=_clean_env(),
                          capture_output=True, text=True, timeout=timeout)


def _stdout(out: subprocess.CompletedProcess[str]) -> str:
    """The stdout of a command that must have succeeded (else fail with both streams)."""
    assert out.returncode == 0, f"exit {out.returncode}\n{out.stderr}\n{out.stdout}"
    return out.stdout


def _last_json_line(out: subprocess.CompletedProcess[str]) -> Any:
    """The JSON object on the last line of stdout (anything printed before it is ignored)."""
    lines = _stdout(out).strip().splitlines()
    assert lines, f"no output\n{out.stderr}"
    return json.loads(lines[-1])


def _tree_mb(root: Path) -> float:
    """Sum of the sizes of the files below ``root`` (symlinks counted as links), in MB."""
    total = 0
    for folder, _dirs, names in os.walk(root):
        for name in names:
            total += os.lstat(os.path.join(folder, name)).st_size
    return total / 1e6


def _is_under(path: str | Path, root: Path) -> bool:
    return Path(path).resolve().is_relative_to(root.resolve())


@dataclass(frozen=True)
class RobotVenv:
    """A fresh venv holding ``pip install <repo>`` (no extras)."""

    root: Path
    site_packages: Path

    @property
    def python(self) -> Path:
        return self.root / "bin" / "python"

    @property
    def graspstate(self) -> Path:
        return self.root / "bin" / "graspstate"

    def python_json(self, code: str, *args: str) -> Any:
        """Run ``python -c code args...`` in the venv; the JSON it printed last."""
        return _last_json_line(_run([self.python, "-c", code, *args]))


@pytest.fixture(scope="module")
def robot_venv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RobotVenv]:
    """Build the venv once for the module; removed afterwards (it is hundreds of MB)."""
    root = tmp_path_factory.mktemp("robot") / "venv"
    try:
        yield _install_robot_venv(root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _install_robot_venv(root: Path) -> RobotVenv:
    base_python = getattr(sys, "_base_executable", sys.executable)
    made = _run([base_python, "-m", "venv", root])
    if made.returncode != 0:
        pytest.fail(f"python -m venv failed (exit {made.returncode}):\n{made.stderr}")
    try:
        pip = _run([root / "bin" / "python", "-m", "pip", "install", "-q", REPO],
                   timeout=PIP_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"pip install {REPO} took over {PIP_TIMEOUT_S} s:\n{exc.stderr!r}")
    if pip.returncode != 0:
        pytest.fail(f"pip install {REPO} failed (exit {pip.returncode}):\n{pip.stderr}")
    site = _last_json_line(_run([root / "bin" / "python", "-c",
                                 "import json, sysconfig; "
                                 "print(json.dumps(sysconfig.get_path('purelib')))"]))
    return RobotVenv(root=root, site_packages=Path(site))


def test_robot_set_has_no_heavy_packages(robot_venv: RobotVenv) -> None:
    found = robot_venv.python_json(
        "import importlib.util, json, sys; "
        "print(json.dumps({x: importlib.util.find_spec(x) is not None for x in sys.argv[1:]}))",
        *HEAVY_PACKAGES)
    assert found == dict.fromkeys(HEAVY_PACKAGES, False)


def test_every_robot_module_imports_from_site_packages(robot_venv: RobotVenv) -> None:
    report = robot_venv.python_json(_IMPORT_ALL, *NEEDS_EXTRA)
    failures: dict[str, str] = report["failures"]
    imported: dict[str, str | None] = report["imported"]
    for name, why in sorted(failures.items()):
        print(f"does not import without extras: {name}: {why}")
    assert failures == {}
    assert len(imported) >= MIN_MODULES, sorted(imported)
    assert report["path"] and all(_is_under(p, robot_venv.site_packages)
                                  for p in report["path"]), report["path"]
    outside = {name: file for name, file in imported.items()
               if file is None or not _is_under(file, robot_venv.site_packages)}
    assert outside == {}


def test_models_command_without_mujoco(robot_venv: RobotVenv) -> None:
    report = json.loads(_stdout(_run([robot_venv.graspstate, "models", "--json"])))
    assert report["errors"] == []
    assert report["mujoco"] is None
    assert len(report["hand"]["joints"]) == 16
    assert report["hand"]["mujoco_bodies"] is None
    assert _is_under(report["hand"]["urdf"], robot_venv.site_packages), report["hand"]["urdf"]
    assert len(report["objects"]) == 5


def test_eval_command_on_a_shipped_recording(robot_venv: RobotVenv) -> None:
    recording = REPO / "recordings" / "ketchup.mcap"
    report = json.loads(_stdout(_run([robot_venv.graspstate, "eval", recording,
                                      "--modes", "joints+torque", "--duration", "3", "--json"])))
    [rec] = report["recordings"]
    assert rec["scenario"] == "ketchup"
    [result] = rec["results"]
    assert result["mode"] == "joints+torque"
    err = result["terminal_pos_err_mm"]
    assert isinstance(err, int | float) and math.isfinite(err) and err < 50.0, result


def test_model_data_comes_from_site_packages(robot_venv: RobotVenv) -> None:
    paths = robot_venv.python_json(
        "import json\n"
        "from graspstate.common.models.hand import DEFAULT_HAND_URDF\n"
        "from graspstate.common.models.objects import OBJECTS_DIR\n"
        "print(json.dumps({'urdf': str(DEFAULT_HAND_URDF), 'objects': str(OBJECTS_DIR)}))")
    for path in paths.values():
        assert _is_under(path, robot_venv.site_packages), paths
        assert Path(path).exists(), paths


def test_no_generic_top_level_names(robot_venv: RobotVenv) -> None:
    raised = robot_venv.python_json(
        "import importlib, json, sys\n"
        "raised = {}\n"
        "for name in sys.argv[1:]:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except BaseException as exc:\n"
        "        raised[name] = type(exc).__name__\n"
        "    else:\n"
        "        raised[name] = None\n"
        "print(json.dumps(raised))",
        "common", "services", "cli")
    assert raised == dict.fromkeys(("common", "services", "cli"), "ModuleNotFoundError")


def test_robot_install_is_smaller_than_the_dev_venv(robot_venv: RobotVenv) -> None:
    mb = _tree_mb(robot_venv.site_packages)
    print(f"robot install: {mb:.0f} MB")
    # The suite itself runs in the full (dev) install: compare with its site-packages.
    dev_mb = _tree_mb(Path(sysconfig.get_path("purelib")))
    print(f"dev venv: {dev_mb:.0f} MB")
    assert 0 < mb < dev_mb


def test_help_works_and_a_missing_extra_is_named(robot_venv: RobotVenv) -> None:
    assert "eval" in _stdout(_run([robot_venv.graspstate, "--help"]))
    out = _run([robot_venv.graspstate, "sim", "--help"])
    assert out.returncode == 2
    assert "needs `mujoco`" in out.stderr and "graspstate[sim]" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
