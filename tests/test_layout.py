"""The layout: a module's folder path is its import path, and each module has one name.

The package ``graspstate`` is a PEP 420 namespace with three portions, one per source folder
(``common/``, ``services/``, ``cli/``), each holding ``graspstate/<folder>/...``. These tests
import every module of the tree by the name its path gives and check that the module found is that
file; that the package walk finds every module (static tools see what Python sees); that the
source folders expose nothing but ``graspstate`` (so no generic top-level name is importable
through the install); and that ``graspstate service --help`` lists exactly the services present.
"""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import graspstate
from graspstate.cli.service import SERVICES

REPO = Path(__file__).resolve().parents[1]
SOURCE_ROOTS = ("common", "services", "cli")


def _tree_modules() -> dict[str, Path]:
    """Import name -> file of every module under the source folders, from the paths alone."""
    out: dict[str, Path] = {}
    for root in SOURCE_ROOTS:
        for path in sorted((REPO / root).rglob("*.py")):
            rel = path.relative_to(REPO / root).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


MODULES = _tree_modules()


def test_the_tree_has_the_expected_portions() -> None:
    assert len(MODULES) >= 50
    for root in SOURCE_ROOTS:
        portion = REPO / root / "graspstate"
        assert portion.is_dir()
        # A namespace portion: an __init__.py here would make one folder shadow the others.
        assert not (portion / "__init__.py").exists(), portion
        assert (portion / root / "__init__.py").is_file()
        # The install puts each source folder on sys.path: it must expose only `graspstate`.
        assert sorted(p.name for p in (REPO / root).iterdir()
                      if p.name != "__pycache__" and not p.name.startswith(".")) == ["graspstate"]


@pytest.mark.parametrize("name", sorted(n for n in MODULES if not n.endswith("__main__")))
def test_module_imports_from_its_own_path(name: str) -> None:
    module = importlib.import_module(name)
    assert module.__file__ is not None
    assert Path(module.__file__).resolve() == MODULES[name].resolve()


def test_package_walk_finds_every_module() -> None:
    # What pkgutil (and so editors and documentation tools) sees through the installed path
    # entries, against what the folders hold.
    walked = {m.name for m in pkgutil.walk_packages(graspstate.__path__, "graspstate.",
                                                    onerror=lambda name: None)}
    assert walked == set(MODULES) - {"graspstate"}


def test_no_module_is_reachable_under_a_second_name() -> None:
    # The repository's top-level folders are not packages: with the repository root on sys.path
    # (as under pytest), the short names a reader might guess find nothing, and after every
    # module of the tree was imported no module is loaded under a folder-rooted name.
    for name in MODULES:
        if not name.endswith("__main__"):
            importlib.import_module(name)
    for alias in ("common.messages", "services.player", "cli.service", "common.frames"):
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(alias)
    loaded = [m for m in sys.modules
              if m.split(".")[0] in SOURCE_ROOTS and getattr(sys.modules[m], "__file__", None)]
    assert loaded == []


def test_no_generic_top_level_name_is_installed() -> None:
    code = ("import importlib.util, json; print(json.dumps([importlib.util.find_spec(n) is None "
            "for n in ('common', 'services', 'cli')]))")
    out = subprocess.run([sys.executable, "-c", code], cwd="/", capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[true, true, true]"


def test_service_list_is_the_services_that_exist() -> None:
    present = {p.parent.name for p in (REPO / "services/graspstate/services").glob("*/service.py")}
    assert set(SERVICES) == present
    out = subprocess.run([sys.executable, "-m", "graspstate.cli", "service", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for name in present:
        assert name in out.stdout
    for missing in ("fusion", "vision", "kinematics", "torque", "sim"):
        if missing not in present:
            assert f"    {missing} " not in out.stdout
